"""Energy benchmark (issue 16): the plan against the geometry-only baseline on varied synthetic sites.

Each site is generated (`synthetic.generator`, one site per style: campus, courtyard, riverside,
street, harbour, suburb), planned end to end with `semplan plan` (all sites share one artifact store, so
the semantic model is trained once) and measured from its output folder:

- the three ratios against the geometric baseline (every surface at 15 m, 80 % / 70 % overlap, same
  shell and solver): energy by the paper's distance-proportional model (= ratio of distances flown),
  images, and coverage per class (plan - baseline, points);
- the transit share of the plan's path: legs into transit rows (view_id = -1: take-off, detours,
  landing) plus legs between two photos of different classes, over the whole path (home legs included);
- ACO vs LKH on the plan's energy graph (the same solver objective, the tour energy compared).

    PYTHONPATH=$PWD .venv/bin/python bench/bench_energy.py [--sites 6] [--work /tmp/bench_energy]
        [--seed-offset K] [--styles campus,street] [--breakdown] [--measure-only]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.spatial import cKDTree

from semplan_ops.core.params import PlanParams, SynthParams
from semplan_ops.viewpoints.strip_gaps import on_segments

#: (name, seed, SynthParams overrides): one site per style of `synthetic.styles` (unseen seeds).
SITES = (
    ("campus", 31, {"style": "campus"}),
    ("courtyard", 32, {"style": "courtyard"}),
    ("riverside", 33, {"style": "riverside"}),
    ("street", 34, {"style": "street"}),
    ("harbour", 35, {"style": "harbour"}),
    ("suburb", 36, {"style": "suburb"}),
)


def on_line_stops(views: pd.DataFrame) -> np.ndarray:
    """view_ids of the stop photos flown on a strip's line (`strip_gaps.cut_strips_at_stops`): a stop
    (strip_id -1) on the segment between two of its four nearest strip photos (`strip_gaps.on_segments`; a
    piece between two cuts may be one photo, a stop), found in viewpoints.parquet as the evaluator sees it."""
    strips = views[views["strip_id"] >= 0]
    stops = views[views["strip_id"] < 0]
    if len(strips) < 2 or not len(stops):
        return np.zeros(0, dtype=np.int64)
    xyz = strips[["x", "y", "z"]].to_numpy(np.float64)
    p = stops[["x", "y", "z"]].to_numpy(np.float64)
    k = min(4, len(xyz))
    nn = cKDTree(xyz).query(p, k=k)[1].reshape(len(p), k)
    i, j = np.triu_indices(k, 1)
    on = on_segments(p, xyz[nn[:, i]], xyz[nn[:, j]]) >= 0
    return stops["view_id"].to_numpy()[on]


def transit_share(out: Path) -> tuple[float, float, dict]:
    """(transit share of the path, path length m, {class: share of the path flown into its photos
    within the class}) of a plan's output folder. Transit: legs into view_id = -1 rows (take-off,
    detours, landing at home) plus legs into a photo whose previous photo in the sortie has another
    class, over the whole path; a leg into or out of a stop flown on a sweep's line (`on_line_stops`)
    is part of the sweep, not a class switch. A sortie starts and ends at home (its last row)."""
    route = pd.read_parquet(out / "route.parquet")
    views = pd.read_parquet(out / "viewpoints.parquet")
    on_line = set(on_line_stops(views).tolist())
    views = views.set_index("view_id")
    xyz = route[["x", "y", "z"]].to_numpy(np.float64)
    sortie = route["sortie"].to_numpy()
    first = np.r_[True, sortie[1:] != sortie[:-1]]
    last = np.r_[sortie[1:] != sortie[:-1], True]
    home = pd.DataFrame(xyz[last], index=sortie[last]).loc[sortie].to_numpy()
    prev = np.vstack([xyz[:1], xyz[:-1]])
    prev[first] = home[first]
    leg = np.linalg.norm(xyz - prev, axis=1)
    cls = route["view_id"].map(views["class"])
    photo = route["view_id"].to_numpy() >= 0
    prev_cls = cls.where(photo).groupby(sortie).transform(lambda c: c.ffill().shift())
    prev_vid = route["view_id"].where(photo).groupby(sortie).transform(lambda c: c.ffill().shift())
    along = route["view_id"].isin(on_line).to_numpy() | prev_vid.isin(on_line).to_numpy()
    switch = photo & prev_cls.notna().to_numpy() & (prev_cls.to_numpy() != cls.to_numpy()) & ~along
    total = leg.sum()
    inside = photo & ~switch
    by_class = {str(c): float(leg[inside & (cls.to_numpy() == c)].sum() / total) for c in sorted(set(cls[photo]))}
    return float((leg[~photo].sum() + leg[switch].sum()) / total), float(total), by_class


def view_kinds(views: pd.DataFrame) -> pd.Series:
    """Kind of each photo (by view_id) for the path breakdown: building views as facade (|n_z| <= 0.7),
    roof, crease (line targets), point or closure (added by the coverage closure); terrain views by class
    (point views as "<class> point")."""
    cls = views["class"].astype(str).to_numpy()
    kind = views["kind"].astype(str).to_numpy()
    roof = views["target_nz"].to_numpy(np.float64) > 0.7
    out = np.where(kind == "point", np.char.add(cls.astype(str), " point"), cls)
    out = np.where(cls == "building", np.select([kind == "line", kind == "point", roof],
                                                ["crease", "building point", "roof"], "facade"), out)
    if "closure_patch" in views.columns:
        out = np.where(views["closure_patch"].to_numpy() >= 0, np.char.add("closure ", cls.astype(str)), out)
    return pd.Series(out, index=views["view_id"].to_numpy())


def path_breakdown(route: pd.DataFrame, views: pd.DataFrame) -> pd.DataFrame:
    """Where the path goes: one row per hop between consecutive photos of a sortie (the legs from one
    photo to the next, detour corners included) and per sortie's flight to its first and from its last
    photo ("home"). Columns: cat ("strip" inside one strip, "sweep stop" into or out of a stop flown on a
    sweep's line (`on_line_stops`), "building hop" between two strips or views
    of one building, "class hop" between two views of one class off buildings, "switch" between buildings or
    classes, "home"), kind (of the photo the hop arrives at, `view_kinds`), m (path), detour_m (m minus
    the straight distance), transit_m (legs into transit rows, the transit share's part)."""
    kinds = view_kinds(views)
    v = views.set_index("view_id")
    xyz = route[["x", "y", "z"]].to_numpy(np.float64)
    vid = route["view_id"].to_numpy()
    sortie = route["sortie"].to_numpy()
    first = np.r_[True, sortie[1:] != sortie[:-1]]
    last = np.r_[sortie[1:] != sortie[:-1], True]
    home = pd.DataFrame(xyz[last], index=sortie[last]).loc[sortie].to_numpy()
    prev = np.vstack([xyz[:1], xyz[:-1]])
    prev[first] = home[first]
    leg = np.linalg.norm(xyz - prev, axis=1)
    strip, bid, cls = v["strip_id"], v["building_id"], v["class"]
    on_line = set(on_line_stops(views).tolist())
    rows = []
    for s in np.unique(sortie):
        idx = np.flatnonzero(sortie == s)
        ph = idx[vid[idx] >= 0]
        if not len(ph):
            continue
        for lo, hi in ((idx[0], ph[0]), (ph[-1] + 1, idx[-1])):
            rows.append(("home", "home", leg[lo:hi + 1].sum(), 0.0, leg[lo:hi + 1].sum()))
        for a, b in zip(ph[:-1], ph[1:]):
            va, vb = vid[a], vid[b]
            if strip[va] >= 0 and strip[va] == strip[vb]:
                cat = "strip"
            elif va in on_line or vb in on_line:
                cat = "sweep stop"
            elif bid[va] >= 0 and bid[va] == bid[vb]:
                cat = "building hop"
            elif bid[va] < 0 and bid[vb] < 0 and cls[va] == cls[vb]:
                cat = "class hop"
            else:
                cat = "switch"
            m = leg[a + 1:b + 1].sum()
            rows.append((cat, kinds[vb], m, m - np.linalg.norm(xyz[b] - xyz[a]), leg[a + 1:b].sum()))
    return pd.DataFrame(rows, columns=["cat", "kind", "m", "detour_m", "transit_m"])


def print_breakdown(label: str, route: pd.DataFrame, views: pd.DataFrame) -> None:
    """Print `path_breakdown` per category and per (category, photo kind): km, share of the path, hops."""
    b = path_breakdown(route, views)
    total = b["m"].sum()
    photos = view_kinds(views).reindex(route["view_id"][route["view_id"] >= 0]).value_counts()
    print(f"  {label}: path {total / 1e3:.2f} km, photos " + ", ".join(f"{k} {n}" for k, n in photos.items()))
    for cat, g in b.groupby("cat"):
        per = g.groupby("kind")["m"].agg(["sum", "count"]).sort_values("sum", ascending=False)
        print(f"    {cat:12s} {g['m'].sum() / 1e3:6.2f} km {g['m'].sum() / total:5.1%} (detours +{g['detour_m'].sum():.0f} m, "
              f"into transit rows {g['transit_m'].sum() / total:.1%}): "
              + ", ".join(f"{k} {r['sum'] / total:.1%} ({int(r['count'])}, {r['sum'] / r['count']:.1f} m)"
                          for k, r in per.iterrows()))


def breakdowns(artifacts: Path, site: str) -> None:
    """Path breakdown of the plan and of the geometric baseline from the artifact store."""
    from upath import UPath

    from semplan_dag.io_manager import load_artifact

    store = UPath(artifacts)
    views = load_artifact(store / "coverage_closure" / f"{site}.zarr", "bundle").tables["views"]
    print_breakdown("plan", load_artifact(store / "aco_route" / f"{site}.parquet", "table"), views)
    print_breakdown("geometric baseline",
                    load_artifact(store / "baseline_geometric_route" / f"{site}.zarr", "bundle").tables["route"],
                    load_artifact(store / "baseline_geometric" / f"{site}.parquet", "table"))


def aco_vs_lkh(artifacts: Path, site: str, params: PlanParams) -> float:
    """Tour energy of the ACO over LKH's on the plan's stored energy graph (same objective)."""
    from upath import UPath

    from semplan_dag.io_manager import load_artifact
    from semplan_ops.route.aco import solve_aco, solve_lkh
    from semplan_ops.route.energy import EnergyGraph

    graph = EnergyGraph.from_arrays(load_artifact(UPath(artifacts) / "energy_graph" / f"{site}.zarr", "bundle").arrays)
    lkh = solve_lkh(graph, cluster_switch_j=params.route.cluster_switch_j)
    return solve_aco(graph, params.route).energy_j / lkh.energy_j


def main() -> None:
    from semplan_ops.synthetic.generator import synth_site_dir

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sites", type=int, default=6)
    ap.add_argument("--work", type=Path, default=Path("/tmp/bench_energy"))
    ap.add_argument("--seed-offset", type=int, default=0,
                    help="added to every site's seed (other unseen sites of the same styles)")
    ap.add_argument("--styles", default="", help="comma-separated subset of the styles (default all)")
    ap.add_argument("--breakdown", action="store_true",
                    help="print where the path goes (strips, hops, switches, home) for the plan and the baseline")
    ap.add_argument("--measure-only", action="store_true", help="skip planning, measure the plans already in --work")
    args = ap.parse_args()
    work = args.work.resolve()
    (work / "sites").mkdir(parents=True, exist_ok=True)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(Path(__file__).resolve().parents[1]),
                                                        os.environ.get("PYTHONPATH", "")])}
    semplan = [sys.executable, "-m", "semplan_dag.cli"]
    rows = []
    chosen = [s for s in SITES if not args.styles or s[0] in args.styles.split(",")][:args.sites]
    for style, seed, over in chosen:
        seed += args.seed_offset
        name = style if args.seed_offset == 0 else f"{style}{seed}"
        site_dir = work / "sites" / name
        if not (site_dir / "mesh.ply").exists():
            synth_site_dir(seed, site_dir, SynthParams(**over))
        out = work / "out" / name
        t = time.perf_counter()
        if not args.measure_only:
            run = subprocess.run([*semplan, "plan", str(site_dir), "--out", str(out), "--artifacts",
                                  str(work / "artifacts")], cwd=work, env=env, capture_output=True, text=True)
        seconds = time.perf_counter() - t
        if not (out / "report.json").exists():
            print(f"{name}: plan failed" + ("" if args.measure_only else
                                            f" ({run.returncode}): {run.stderr.strip().splitlines()[-1:]}"))
            continue
        report = json.loads((out / "report.json").read_text())
        g = report["comparison"]["baselines"]["geometric"]
        share, path, by_class = transit_share(out)
        ratio = aco_vs_lkh(work / "artifacts", name, PlanParams.from_toml(site_dir / "site.toml"))
        rows.append({"site": name, "images": g["images_ratio"], "energy_paper": g["paper_energy_ratio"],
                     "energy_ours": g["energy_ratio"], "transit": share, "aco_lkh": ratio,
                     "sorties": report["n_sorties"], **{f"d_{c}": v for c, v in g["coverage_delta"].items()},
                     "n_img": report["n_images"], "n_img_base": g["figures"]["n_images"], "path_km": path / 1e3,
                     "path_base_km": g["figures"]["path_length_m"] / 1e3, "seconds": seconds})
        r = rows[-1]
        print(f"{name:10s} images {r['n_img']}/{r['n_img_base']} = {r['images']:.3f}  energy (paper) "
              f"{r['path_km']:.2f}/{r['path_base_km']:.2f} km = {r['energy_paper']:.3f}  energy (ours) "
              f"{r['energy_ours']:.3f}  transit {r['transit']:.1%}  ACO/LKH {r['aco_lkh']:.4f}  sorties {r['sorties']}  "
              + " ".join(f"{c[2:]} {v:+.3f}" for c, v in r.items() if c.startswith("d_"))
              + f"  ({seconds:.0f} s)", flush=True)
        print("           plan path by class: " + ", ".join(f"{c} {v:.0%}" for c, v in by_class.items()), flush=True)
        if args.breakdown:
            breakdowns(work / "artifacts", name)
    if rows:
        df = pd.DataFrame(rows)
        print(f"median over {len(df)} sites: images {df['images'].median():.3f} (max {df['images'].max():.3f}), "
              f"energy (paper model) {df['energy_paper'].median():.3f} (max {df['energy_paper'].max():.3f}), "
              f"transit {df['transit'].median():.1%} (max {df['transit'].max():.1%}), "
              f"ACO/LKH max {df['aco_lkh'].max():.4f}")
        for c in [c for c in df.columns if c.startswith("d_")]:
            print(f"  coverage {c[2:]} plan - baseline: min {df[c].min():+.3f}, median {statistics.median(df[c].dropna()):+.3f}")


if __name__ == "__main__":
    main()
