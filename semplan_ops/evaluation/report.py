"""Plan report: `report.json` content, the comparison table, the plotly figures of `report_html`, a PNG
figure and a markdown table for the Dagster UI (DESIGN.md output folder).

Inputs are the `evaluate.evaluate_plan` dict of the plan and the `evaluate.compare` dict against the
baselines (which repeats the baselines' figures), plus, for the maps, the mesh, the views and the route
table in LOCAL coordinates. report.html itself is `evaluation.report_html` (jinja2).
"""

from __future__ import annotations

import io
import json
from dataclasses import dataclass

import numpy as np
import pandas as pd
import plotly.graph_objects as go

from semplan_ops.core.labels import CLASS_COLORS, CLASS_NAMES, PHOTO_CLASSES

#: report.json keys (DESIGN.md), in order, before "comparison".
REPORT_KEYS = ("n_images", "energy_wh", "battery_pct", "n_sorties", "path_length_m", "images_by_class",
               "coverage_by_class", "min_clearance_m", "stage_seconds")
#: Cell size (m) of the top-view class map.
MAP_CELL_M = 1.0
#: Faces (about) of the decimated mesh in the report's 3D view.
SCENE_MAX_FACES = 20000
#: Colours of successive sorties on the maps.
_SORTIE_COLORS = ("#d62728", "#1f77b4", "#9467bd", "#ff7f0e", "#17becf", "#e377c2", "#7f7f7f", "#bcbd22")
_CLASS_ORDER = (*PHOTO_CLASSES, "unclassified")


def _hex(code: int) -> str:
    r, g, b = CLASS_COLORS[code]
    return f"#{r:02x}{g:02x}{b:02x}"


_CLASS_HEX = {CLASS_NAMES[c]: _hex(c) for c in CLASS_COLORS}
# Pure yellow/cyan markers vanish on a white page: darker edges for the markers.
_CLASS_EDGE = {"building": "#9a8f00", "ground": "#5c2e00", "vegetation": "#007a00", "water": "#007a7a",
               "unclassified": "#000000"}


def report_json(evaluation: dict, comparison: dict, stage_seconds: dict) -> dict:
    """report.json content: exactly REPORT_KEYS (from the plan's evaluation; stage_seconds {stage: s})
    plus "comparison" (the `evaluate.compare` dict). JSON-serialisable."""
    out = {k: evaluation[k] for k in REPORT_KEYS if k != "stage_seconds"}
    out["stage_seconds"] = {str(k): float(v) for k, v in stage_seconds.items()}
    out["comparison"] = comparison
    return json.loads(json.dumps(out, default=_json_default))


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(f"report: {type(o).__name__} is not JSON-serialisable")


def _plans(evaluation: dict, comparison: dict) -> dict[str, dict]:
    """{plan name: figures} for the plan and each baseline, in the comparison's order."""
    plans = {"semantic plan": {**evaluation, "gsd_median_m": {c: g["median_m"]
                                                              for c, g in evaluation["gsd_by_class"].items()}}}
    for name, b in comparison.get("baselines", {}).items():
        plans[name] = {**b["figures"], "gsd_median_m": b["gsd_median_m"]}
    return plans


def _classes(evaluation: dict) -> list[str]:
    return [c for c in _CLASS_ORDER if c in evaluation["coverage_by_class"]]


def comparison_rows(evaluation: dict, comparison: dict) -> tuple[list[str], list[list[str]]]:
    """Comparison table: (header, rows of str) with one column per plan (plan first) and the plan /
    baseline ratio or coverage difference after each baseline column."""
    plans = _plans(evaluation, comparison)
    names = list(plans)
    header = ["metric", names[0]]
    for n in names[1:]:
        header += [n, f"plan vs {n}"]
    base = comparison.get("baselines", {})

    def row(label, get, fmt, rel):
        cells = [label, fmt(get(plans[names[0]]))]
        for n in names[1:]:
            cells += [fmt(get(plans[n])), rel(n)]
        return cells

    def num(f):
        return lambda v: "n/a" if v is None else format(v, f)

    def ratio(key):
        return lambda n: "n/a" if base[n][key] is None else f"{base[n][key]:.3f}x"

    rows = [
        row("images", lambda p: p["n_images"], num("d"), ratio("images_ratio")),
        row("energy, paper model (~ path)", lambda p: p["path_length_m"], num(".0f"), ratio("paper_energy_ratio")),
        row("energy (Wh)", lambda p: p["energy_wh"], num(".1f"), ratio("energy_ratio")),
        row("battery (%)", lambda p: p["battery_pct"], num(".1f"), lambda n: ""),
        row("sorties", lambda p: p["n_sorties"], num("d"), lambda n: ""),
        row("path length (m)", lambda p: p["path_length_m"], num(".0f"), ratio("path_ratio")),
        row("min clearance to mesh (m)", lambda p: p["min_clearance_m"], num(".2f"), lambda n: ""),
    ]
    for c in _classes(evaluation):
        rows.append(row(f"coverage {c} (H >= 1.3)", lambda p, c=c: p["coverage_by_class"].get(c), num(".3f"),
                        lambda n, c=c: _signed(base[n]["coverage_delta"].get(c))))
    for c in _classes(evaluation):
        rows.append(row(f"GSD median {c} (mm)", lambda p, c=c: _mm(p["gsd_median_m"].get(c)), num(".2f"),
                        lambda n, c=c: _finer(base[n]["gsd_median_ratio"].get(c))))
    return header, rows


def _signed(v) -> str:
    return "n/a" if v is None else f"{v:+.3f}"


def _finer(v) -> str:
    """gsd_median_ratio (baseline median / plan median) in words: > 1 = the plan's pixels are finer."""
    if v is None or not v > 0:
        return "n/a"
    return f"{v:.2f}x finer" if v >= 1.0 else f"{1.0 / v:.2f}x coarser"


def _mm(v):
    return None if v is None else 1000.0 * v


def report_markdown(evaluation: dict, comparison: dict) -> str:
    """The comparison table as a markdown table (Dagster metadata)."""
    header, rows = comparison_rows(evaluation, comparison)
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def class_map(vertices, faces, face_labels, cell_m: float = MAP_CELL_M):
    """Top-view class raster over the mesh's x/y extent: label of the highest face centroid per cell.

    Returns (codes (ny, nx) int (-1 = empty), x0, y0 cell-centre origin in m, cell_m).
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    c = vertices[np.asarray(faces, dtype=np.int64)].mean(axis=1)
    lo = vertices[:, :2].min(axis=0)
    nx, ny = np.maximum(np.ceil((vertices[:, :2].max(axis=0) - lo) / cell_m - 1e-9).astype(np.int64), 1)
    ij = np.minimum(np.floor((c[:, :2] - lo) / cell_m).astype(np.int64), [nx - 1, ny - 1])
    grid = np.full((ny, nx), -1, dtype=np.int64)
    srt = np.argsort(c[:, 2], kind="stable")
    # Later (higher) writes win: the top surface's class.
    grid[ij[srt, 1], ij[srt, 0]] = np.asarray(face_labels, dtype=np.int64)[srt]
    return grid, lo[0] + cell_m / 2, lo[1] + cell_m / 2, cell_m


def decimate_by_class(vertices, faces, face_labels, max_faces: int = SCENE_MAX_FACES):
    """Quadric-decimated copy of the mesh for display, each class decimated separately so the face
    classes survive -> (vertices (V', 3), faces (F', 3), labels (F',)), about max_faces faces."""
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    labels = np.asarray(face_labels, dtype=np.int64)
    if len(faces) <= max_faces:
        return vertices, faces, labels
    import open3d as o3d  # only to decimate: a report re-drawn from a stored `ReportScene` never loads it

    vs, fs, ls, offset = [], [], [], 0
    for code in np.unique(labels):
        sel = faces[labels == code]
        used, inv = np.unique(sel, return_inverse=True)
        mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(vertices[used]),
                                         o3d.utility.Vector3iVector(inv.reshape(-1, 3).astype(np.int32)))
        target = max(4, int(round(max_faces * len(sel) / len(faces))))
        dec = mesh.simplify_quadric_decimation(target)
        v, f = np.asarray(dec.vertices), np.asarray(dec.triangles, dtype=np.int64)
        vs.append(v)
        fs.append(f + offset)
        ls.append(np.full(len(f), code))
        offset += len(v)
    return np.vstack(vs), np.vstack(fs), np.concatenate(ls)


@dataclass(frozen=True)
class ReportScene:
    """The mesh as the report draws it: a display copy decimated by class (`decimate_by_class`;
    vertices (V', 3), faces (F', 3), labels (F',), LOCAL m) and the top-view class raster (`class_map`:
    class_grid (ny, nx) codes, -1 = empty, cell centres from x0, y0, cell_m in m). It depends only on
    the mesh and its labels, so it can be made once and reused by every report of the same mesh."""

    vertices: np.ndarray
    faces: np.ndarray
    labels: np.ndarray
    class_grid: np.ndarray
    x0: float
    y0: float
    cell_m: float

    @classmethod
    def of_mesh(cls, vertices, faces, face_labels, max_faces: int = SCENE_MAX_FACES) -> "ReportScene":
        """The scene of a mesh (vertices (V, 3), faces (F, 3), face_labels (F,)), about max_faces faces."""
        grid, x0, y0, cell = class_map(vertices, faces, face_labels)
        v, f, lab = decimate_by_class(vertices, faces, face_labels, max_faces)
        return cls(v, f, lab, grid, float(x0), float(y0), float(cell))


def _route_xyz(route: pd.DataFrame):
    """Per sortie: (sortie, xyz (k, 3)) of the flown polyline."""
    return [(int(s), g[["x", "y", "z"]].to_numpy(np.float64)) for s, g in route.groupby("sortie", sort=True)]


def _photo_views(views: pd.DataFrame, route: pd.DataFrame) -> pd.DataFrame:
    ids = route.loc[route["view_id"] >= 0, "view_id"].to_numpy(np.int64)
    return views[views["view_id"].isin(ids)]


def map_figure(scene: ReportScene, views, route, home=None, patches=None) -> go.Figure:
    grid, x0, y0, cell = scene.class_grid, scene.x0, scene.y0, scene.cell_m
    codes = sorted(CLASS_COLORS)
    # Discrete colour scale: code k maps to the band [k, k+1) / n; empty cells white.
    scale = []
    n = len(codes) + 1
    for k, col in enumerate(["#ffffff"] + [_CLASS_HEX[CLASS_NAMES[c]] for c in codes]):
        scale += [[k / n, col], [(k + 1) / n, col]]
    z = (grid + 1).astype(float)
    fig = go.Figure()
    fig.add_trace(go.Heatmap(z=z, x0=x0, dx=cell, y0=y0, dy=cell, colorscale=scale, zmin=0, zmax=n,
                             showscale=False, opacity=0.45, hoverinfo="skip", name="class map"))
    for s, xyz in _route_xyz(route):
        fig.add_trace(go.Scatter(x=xyz[:, 0], y=xyz[:, 1], mode="lines", name=f"sortie {s}",
                                 line={"color": _SORTIE_COLORS[(s - 1) % len(_SORTIE_COLORS)], "width": 1.5}))
    photos = _photo_views(views, route)
    for c in _CLASS_ORDER:
        v = photos[photos["class"] == c]
        if len(v):
            fig.add_trace(go.Scatter(x=v["x"], y=v["y"], mode="markers", name=f"{c} views ({len(v)})",
                                     marker={"size": 5, "color": _CLASS_HEX[c],
                                             "line": {"color": _CLASS_EDGE[c], "width": 1}},
                                     text=v["view_id"].astype(str), hovertemplate="view %{text}<extra></extra>"))
    if patches is not None and len(patches):
        fig.add_trace(go.Scatter(x=patches["x"], y=patches["y"], mode="markers", name=f"open patches ({len(patches)})",
                                 marker={"size": 9, "symbol": "x", "color": "#ff7f00"},
                                 text=patches.get("reason", pd.Series([""] * len(patches))).astype(str),
                                 hovertemplate="open patch: %{text}<extra></extra>"))
    if home is not None:
        fig.add_trace(go.Scatter(x=[home[0]], y=[home[1]], mode="markers+text", name="home (take-off, landing)",
                                 text=["H"], textposition="top center",
                                 marker={"size": 14, "symbol": "star", "color": "black"}))
    fig.update_layout(title="Top view: route by sortie, views by class", height=700,
                      xaxis={"title": "x east (m)", "scaleanchor": "y"}, yaxis={"title": "y north (m)"},
                      margin={"l": 50, "r": 10, "t": 40, "b": 40}, legend={"orientation": "h"})
    return fig


def scene_figure(scene: ReportScene, views, route) -> go.Figure:
    v, f, lab = scene.vertices, scene.faces, scene.labels
    colors = [_CLASS_HEX[CLASS_NAMES.get(int(c), "unclassified")] for c in lab]
    fig = go.Figure()
    fig.add_trace(go.Mesh3d(x=v[:, 0], y=v[:, 1], z=v[:, 2], i=f[:, 0], j=f[:, 1], k=f[:, 2],
                            facecolor=colors, flatshading=True, name="proxy mesh", hoverinfo="skip"))
    photos = _photo_views(views, route)
    for c in _CLASS_ORDER:
        p = photos[photos["class"] == c]
        if len(p):
            fig.add_trace(go.Scatter3d(x=p["x"], y=p["y"], z=p["z"], mode="markers", name=f"{c} views",
                                       marker={"size": 2, "color": _CLASS_EDGE[c]}))
    for s, xyz in _route_xyz(route):
        fig.add_trace(go.Scatter3d(x=xyz[:, 0], y=xyz[:, 1], z=xyz[:, 2], mode="lines", name=f"sortie {s}",
                                   line={"color": _SORTIE_COLORS[(s - 1) % len(_SORTIE_COLORS)], "width": 2}))
    fig.update_layout(title="3D: proxy mesh (decimated), viewpoints and route", height=700,
                      scene={"aspectmode": "data"}, margin={"l": 0, "r": 0, "t": 40, "b": 0})
    return fig


def bar_figures(evaluation: dict, comparison: dict) -> tuple[go.Figure, go.Figure]:
    plans = _plans(evaluation, comparison)
    classes = _classes(evaluation)
    cov, gsd = go.Figure(), go.Figure()
    for name, p in plans.items():
        cov.add_trace(go.Bar(x=classes, y=[p["coverage_by_class"].get(c) for c in classes], name=name))
        gsd.add_trace(go.Bar(x=classes, y=[_mm(p["gsd_median_m"].get(c)) for c in classes], name=name))
    target = [_mm(evaluation["gsd_by_class"][c]["target_m"]) for c in classes]
    gsd.add_trace(go.Scatter(x=classes, y=target, mode="markers", name="target GSD",
                             marker={"symbol": "line-ew-open", "size": 30, "color": "black", "line": {"width": 3}}))
    cov.update_layout(title="Coverage: fraction of class area with H >= 1.3", barmode="group", height=420,
                      yaxis={"range": [0, 1.05]})
    gsd.update_layout(title="Achieved GSD (median of the nearest view per sample), mm/pixel", barmode="group",
                      height=420)
    return cov, gsd


def num(v, f) -> str:
    return "n/a" if v is None else format(v, f)


def report_figures_png(evaluation: dict, comparison: dict, vertices, faces, face_labels, views: pd.DataFrame,
                       route: pd.DataFrame, dpi: int = 90, scene: ReportScene | None = None) -> bytes:
    """PNG (bytes) with the top-view route map, coverage bars, GSD bars and images/energy bars
    (matplotlib, Agg), for Dagster metadata. scene: the mesh's `ReportScene` when already made (its
    class map is used; else the class map is made from vertices, faces, face_labels)."""
    # A bare Figure renders with Agg and leaves pyplot's global backend alone; matplotlib is imported
    # only when a figure is drawn.
    from matplotlib.figure import Figure

    plans = _plans(evaluation, comparison)
    classes = _classes(evaluation)
    fig = Figure(figsize=(14, 11), dpi=dpi)
    ax = fig.subplots(2, 2)
    if scene is None:
        grid, x0, y0, cell = class_map(vertices, faces, face_labels)
    else:
        grid, x0, y0, cell = scene.class_grid, scene.x0, scene.y0, scene.cell_m
    rgb = np.ones(grid.shape + (3,))
    for code, col in CLASS_COLORS.items():
        rgb[grid == code] = np.asarray(col) / 255.0
    m = ax[0, 0]
    m.imshow(rgb, origin="lower", alpha=0.45, extent=(x0 - cell / 2, x0 + (grid.shape[1] - 0.5) * cell,
                                                      y0 - cell / 2, y0 + (grid.shape[0] - 0.5) * cell))
    for s, xyz in _route_xyz(route):
        m.plot(xyz[:, 0], xyz[:, 1], lw=0.8, color=_SORTIE_COLORS[(s - 1) % len(_SORTIE_COLORS)], label=f"sortie {s}")
    photos = _photo_views(views, route)
    for c in _CLASS_ORDER:
        v = photos[photos["class"] == c]
        if len(v):
            m.scatter(v["x"], v["y"], s=6, color=_CLASS_HEX[c], edgecolors=_CLASS_EDGE[c], linewidths=0.4,
                      label=f"{c} views")
    m.set_aspect("equal")
    m.set_title("Top view: route by sortie, views by class")
    m.legend(fontsize=7, loc="upper right")
    width = 0.8 / max(len(plans), 1)
    xs = np.arange(len(classes))
    for k, (name, p) in enumerate(plans.items()):
        off = (k - (len(plans) - 1) / 2) * width
        ax[0, 1].bar(xs + off, [p["coverage_by_class"].get(c, np.nan) for c in classes], width, label=name)
        ax[1, 0].bar(xs + off, [_mm(p["gsd_median_m"].get(c)) or np.nan for c in classes], width, label=name)
    ax[1, 0].scatter(xs, [_mm(evaluation["gsd_by_class"][c]["target_m"]) for c in classes], marker="_", s=900,
                     color="k", label="target GSD")
    for a, t in ((ax[0, 1], "Coverage (fraction of area with H >= 1.3)"), (ax[1, 0], "Median GSD (mm/pixel)")):
        a.set_xticks(xs, classes)
        a.set_title(t)
        a.legend(fontsize=8)
    names = list(plans)
    e = ax[1, 1]
    e.bar(np.arange(len(names)) - 0.2, [plans[n]["n_images"] for n in names], 0.4, label="images")
    e2 = e.twinx()
    e2.bar(np.arange(len(names)) + 0.2, [plans[n]["energy_wh"] for n in names], 0.4, color="tab:orange",
           label="energy (Wh)")
    e.set_xticks(np.arange(len(names)), names)
    e.set_ylabel("images")
    e2.set_ylabel("energy (Wh)")
    e.set_title("Images (left bars) and energy (right bars)")
    # fixed margins: tight_layout measures every label's text extent, a third of the figure's time
    fig.subplots_adjust(left=0.05, right=0.95, bottom=0.05, top=0.96, wspace=0.2, hspace=0.2)
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()
