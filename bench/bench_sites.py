"""Plans measured from outside: synthetic sites of several styles planned end to end by the CLI, then
measured from the output folder only (the DESIGN.md output contract), for the closing notes of issues 14-17.

For every (style, seed): `semplan synth` writes a site, `semplan plan <site> --out <dir>` plans it (one
state folder for all sites, so the semantic model trains once), and this script reads back
  - the mission files present, and report.json's n_images, energy_wh, n_sorties, path_length_m;
  - coverage_by_class, per-building coverage and model kind (report.json `buildings`, issue 14);
  - clearance to the site's own mesh.ply (open3d distance to the surface, not the planner's shell): every
    view of viewpoints.parquet, every route.parquet point and every leg between consecutive route points
    of a sortie sampled at <= 1 m (the climb from home is not in route.parquet and the final descent to
    land at home touches the ground by design: neither is measured);
  - the mission files as their consumers read them (semplan_ops.mission.validate.check_mission_files:
    items per file, fence margin, DJI spacing, photo count vs n_images; issue 17);
  - images / energy ratios vs the geometric baseline (report.json comparison; issue 16);
  - segmentation vs the synthetic ground truth: segmentation.ply's per-face `label` against the site
    mesh's `label` (area-weighted accuracy over labelled faces, building / water IoU; issue 15).
Prints one row per site and writes every figure to --json.

  PYTHONPATH=$PWD .venv/bin/python bench/bench_sites.py --styles suburb,riverside --json /tmp/sites.json
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
import tomllib
from collections import Counter
from pathlib import Path

import numpy as np
import open3d as o3d
import pandas as pd
import trimesh

from semplan_ops.core.labels import BUILDING, UNCLASSIFIED, WATER, fold_sum_labels
from semplan_ops.core.params import SYNTH_STYLES, MissionParams, SafetyParams
from semplan_ops.mission.common import AUTOPILOT_ITEM_BUDGET
from semplan_ops.mission.validate import check_mission_files

REPO = Path(__file__).resolve().parent.parent
#: Legs closer than this to the mesh surface are listed, m.
LEG_CLEARANCE_MIN_M = 2.0
#: Leg sampling step, m.
LEG_STEP_M = 1.0
MISSION_FORMATS = (".waypoints", ".plan", ".kmz")


def run_cli(args: list[str], state: Path, timeout_s: float) -> tuple[int, str, float]:
    """`semplan <args>` in a subprocess with its working directory and state (Dagster home, artifacts,
    sites dir) in `state`; returns (exit status, stdout + stderr, seconds)."""
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""),
               DAGSTER_HOME=str(state / ".semplan" / "dagster"), SEMPLAN_ARTIFACTS=str(state / ".semplan" / "artifacts"),
               SEMPLAN_SITES_DIR=str(state / "sites"))
    t0 = time.perf_counter()
    try:
        done = subprocess.run([sys.executable, "-m", "semplan_dag.cli", *args], cwd=state, env=env,
                              capture_output=True, text=True, timeout=timeout_s)
        return done.returncode, done.stdout + done.stderr, time.perf_counter() - t0
    except subprocess.TimeoutExpired as exc:
        out = (exc.stdout or b"").decode() if isinstance(exc.stdout, bytes) else (exc.stdout or "")
        return -1, out + f"\nTIMEOUT after {timeout_s:.0f} s", time.perf_counter() - t0


def read_ply_faces(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """vertices (V, 3) float64, faces (F, 3) int, per-face `label` (F,) int or None, read by trimesh."""
    mesh = trimesh.load(path, process=False, force="mesh")
    raw = mesh.metadata.get("_ply_raw", {}).get("face", {}).get("data")
    labels = np.asarray(raw["label"]).astype(np.int64) if raw is not None and "label" in raw.dtype.names else None
    return np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces), labels


class SurfaceDistance:
    """Unsigned distance to a triangle mesh's surface (open3d), coordinates shifted by the mesh centre so
    float32 stays mm-accurate for UTM-sized offsets."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray):
        self.centre = vertices.mean(axis=0)
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(o3d.core.Tensor((vertices - self.centre).astype(np.float32)),
                                 o3d.core.Tensor(faces.astype(np.uint32)))

    def __call__(self, points: np.ndarray) -> np.ndarray:
        """points (N, 3) float64, input frame -> (N,) m."""
        if len(points) == 0:
            return np.zeros(0)
        q = o3d.core.Tensor((np.asarray(points, dtype=np.float64) - self.centre).astype(np.float32))
        return self.scene.compute_distance(q).numpy().astype(np.float64)


def landing_rows(route: pd.DataFrame) -> np.ndarray:
    """(N,) bool over route rows sorted by order: a sortie's last row when it is the vertical descent to
    the ground at home (the landing touches the surface by design; measured separately)."""
    r = route.sort_values("order")
    p = r[["x", "y", "z"]].to_numpy(np.float64)
    sortie = r["sortie"].to_numpy()
    last = np.append(sortie[1:] != sortie[:-1], True)
    vertical = np.append(False, np.linalg.norm(p[1:, :2] - p[:-1, :2], axis=1) < 0.1)
    return last & vertical & (r["view_id"].to_numpy() < 0)


def leg_clearance(route: pd.DataFrame, distance: SurfaceDistance) -> tuple[np.ndarray, np.ndarray]:
    """Minimum surface distance of every leg between consecutive route rows of one sortie, sampled at
    <= LEG_STEP_M, the landing descent excluded (`landing_rows`); returns (order of the arriving row (L,), min distance (L,) m)."""
    r = route.sort_values("order")
    p = r[["x", "y", "z"]].to_numpy(np.float64)
    sortie = r["sortie"].to_numpy()
    same = sortie[1:] == sortie[:-1]
    same &= ~landing_rows(r)[1:]
    a, b = p[:-1][same], p[1:][same]
    orders = r["order"].to_numpy()[1:][same]
    n = np.maximum(np.ceil(np.linalg.norm(b - a, axis=1) / LEG_STEP_M).astype(int), 1) + 1
    leg = np.repeat(np.arange(len(a)), n)
    t = np.concatenate([np.linspace(0.0, 1.0, k) for k in n]) if len(n) else np.zeros(0)
    samples = a[leg] + (b - a)[leg] * t[:, None]
    d = distance(samples)
    mins = np.full(len(a), np.inf)
    np.minimum.at(mins, leg, d)
    return orders, mins


def segmentation_scores(gt: np.ndarray, pred: np.ndarray, area: np.ndarray) -> dict:
    """Area-weighted accuracy over faces with a ground-truth class, and building / water IoU."""
    labelled = gt != UNCLASSIFIED
    out = {"accuracy": float(area[labelled & (gt == pred)].sum() / max(area[labelled].sum(), 1e-12)),
           "accuracy_faces": float(np.mean(gt[labelled] == pred[labelled])) if labelled.any() else None}
    for name, code in (("building", BUILDING), ("water", WATER)):
        union = area[(gt == code) | (pred == code)].sum()
        out[f"{name}_iou"] = float(area[(gt == code) & (pred == code)].sum() / union) if union > 0 else None
        out[f"{name}_gt_m2"] = float(area[gt == code].sum())
    return out


def measure(site_dir: Path, out: Path) -> dict:
    """Every figure of one planned site, from the output folder and the site's own files."""
    fig: dict = {}
    site_toml = tomllib.loads((site_dir / "site.toml").read_text()) if (site_dir / "site.toml").exists() else {}
    d_safe = float(site_toml.get("safety", {}).get("d_safe", SafetyParams().d_safe))
    mission = MissionParams(**{k: tuple(map(tuple, v)) if k == "fence_polygon" else v
                               for k, v in site_toml.get("mission", {}).items()})
    budget = mission.max_mission_items or AUTOPILOT_ITEM_BUDGET[mission.autopilot]
    files = sorted(p.name for p in out.iterdir()) if out.is_dir() else []
    fig["files"] = files
    stems = Counter(Path(f).stem for f in files if f.startswith("mission") and Path(f).suffix in MISSION_FORMATS)
    fig["mission_files"] = sum(stems.values())
    fig["mission_written"] = bool(stems) and all(n == len(MISSION_FORMATS) for n in stems.values())
    fig["missing_contract"] = [f for f in ("segmentation.ply", "buildings.ply", "viewpoints.parquet",
                                           "route.parquet", "route.geojson", "report.json", "report.html")
                               if f not in files]
    if "report.json" not in files:
        return fig
    report = json.loads((out / "report.json").read_text())
    for k in ("n_images", "energy_wh", "battery_pct", "n_sorties", "path_length_m", "coverage_by_class",
              "min_clearance_m"):
        fig[k] = report.get(k)
    buildings = report.get("buildings")
    if buildings is None:
        fig["buildings"] = "report.json has no per-building fields"
    else:
        fig["buildings"] = [{k: b.get(k) for k in ("building_id", "model", "model_reason", "coverage", "x", "y")}
                            for b in buildings]
        fig["models"] = dict(Counter(b.get("model") for b in buildings))
        cov = [b["coverage"] for b in buildings if b.get("coverage") is not None]
        fig["building_coverage_min"] = min(cov) if cov else None
        fig["under_target"] = report.get("under_target", [])
    geo = report.get("comparison", {}).get("baselines", {}).get("geometric", {})
    fig["vs_geometric"] = {k: geo.get(k) for k in ("images_ratio", "energy_ratio", "paper_energy_ratio",
                                                   "coverage_delta")}

    # clearance to the site's mesh
    vertices, faces, gt = read_ply_faces(site_dir / "mesh.ply")
    distance = SurfaceDistance(vertices, faces)
    views = pd.read_parquet(out / "viewpoints.parquet")
    route = pd.read_parquet(out / "route.parquet")
    dv = distance(views[["x", "y", "z"]].to_numpy(np.float64))
    route = route.sort_values("order").reset_index(drop=True)
    landing = landing_rows(route)
    dr = distance(route[["x", "y", "z"]].to_numpy(np.float64)[~landing])
    orders, dl = leg_clearance(route, distance)
    close = views.assign(d=dv)[dv < d_safe].sort_values("d")
    fig["clearance"] = {
        "d_safe_m": d_safe, "views_min_m": float(dv.min()) if len(dv) else None,
        "route_points_min_m": float(dr.min()) if len(dr) else None,
        "legs_min_m": float(dl.min()) if len(dl) else None, "n_legs": int(len(dl)),
        "landing_legs_excluded": int(landing.sum()),
        "views_below_d_safe": int(len(close)),
        "views_below_d_safe_list": [{"view_id": int(r.view_id), "class": str(r[close.columns.get_loc("class")]),
                                     "d_m": round(float(r.d), 3), "xyz": [float(r.x), float(r.y), float(r.z)]}
                                    for r in close.head(20).itertuples(index=False)],
        "legs_below_min": int((dl < LEG_CLEARANCE_MIN_M).sum()),
        "legs_below_min_list": [{"order": int(o), "d_m": round(float(d), 3)}
                                for o, d in sorted(zip(orders[dl < LEG_CLEARANCE_MIN_M], dl[dl < LEG_CLEARANCE_MIN_M]),
                                                   key=lambda x: x[1])[:20]]}
    fig["n_views"] = int(len(views))
    fig["n_route_photos"] = int((route["view_id"] >= 0).sum())
    fig["capture"] = dict(Counter(views["capture"])) if "capture" in views else "no capture column"

    # mission files as their consumers read them
    mission_files = {f: (out / f).read_bytes() for f in files if f.startswith("mission") and Path(f).suffix in MISSION_FORMATS}
    problems, mfig = check_mission_files(mission_files, budget, mission.settle_s,
                                         mission.fence_margin_m if mission.geofence else None)
    for fmt, n in mfig["n_images"].items():
        if n != report.get("n_images"):
            problems.append(f"{fmt}: {n} photos in the files, report.json n_images {report.get('n_images')}")
    fig["mission_check"] = {"budget": budget, "problems": problems, **mfig}

    # segmentation vs synthetic ground truth
    seg = out / "segmentation.ply"
    if gt is None:
        fig["segmentation"] = "site mesh has no ground-truth labels"
    else:
        sv, sf, pred = read_ply_faces(seg)
        if pred is None or len(sf) != len(faces) or not np.array_equal(sf, faces):
            fig["segmentation"] = f"segmentation.ply faces ({len(sf)}) differ from the site mesh ({len(faces)})"
        else:
            area = trimesh.triangles.area(vertices[faces])
            fig["segmentation"] = segmentation_scores(fold_sum_labels(gt), pred.astype(np.int64), area)
            fig["segmentation"]["vertex_shift_max_m"] = float(np.abs(sv - vertices).max())
    return fig


def _f(v, fmt: str) -> str:
    return format(v, fmt) if isinstance(v, (int, float)) and v is not None else "-"


HEADER = (f"{'site':<20} {'plan':>6} {'msn':>4} {'imgs':>5} {'Wh':>6} {'srt':>3} {'path m':>6} {'bld':>5} "
          f"{'bmin':>5} {'gnd':>5} {'veg':>5} {'wat':>5} {'models':<14} {'v_clr':>5} {'l_clr':>5} {'<2m':>4} "
          f"{'<ds':>4} {'mprob':>5} {'img/g':>5} {'E/g':>5} {'Ep/g':>5} {'acc':>5} {'bIoU':>5} {'wIoU':>5}")


def row(name: str, r: dict) -> str:
    f = r.get("figures", {})
    cov = f.get("coverage_by_class") or {}
    clr = f.get("clearance", {})
    geo = f.get("vs_geometric", {})
    seg = f.get("segmentation") if isinstance(f.get("segmentation"), dict) else {}
    models = ",".join(f"{n}{k[:4]}" for k, n in sorted((f.get("models") or {}).items()))
    plan = f"{r['plan_seconds']:.0f}s" if r.get("status") == 0 else f"rc{r.get('status')}"
    return (f"{name:<20} {plan:>6} {'yes' if f.get('mission_written') else 'NO':>4} {_f(f.get('n_images'), 'd'):>5} "
            f"{_f(f.get('energy_wh'), '.1f'):>6} {_f(f.get('n_sorties'), 'd'):>3} {_f(f.get('path_length_m'), '.0f'):>6} "
            f"{_f(cov.get('building'), '.3f'):>5} {_f(f.get('building_coverage_min'), '.3f'):>5} "
            f"{_f(cov.get('ground'), '.3f'):>5} {_f(cov.get('vegetation'), '.3f'):>5} {_f(cov.get('water'), '.3f'):>5} "
            f"{models:<14} {_f(clr.get('views_min_m'), '.2f'):>5} {_f(clr.get('legs_min_m'), '.2f'):>5} "
            f"{_f(clr.get('legs_below_min'), 'd'):>4} {_f(clr.get('views_below_d_safe'), 'd'):>4} "
            f"{_f(len(f['mission_check']['problems']) if 'mission_check' in f else None, 'd'):>5} "
            f"{_f(geo.get('images_ratio'), '.3f'):>5} {_f(geo.get('energy_ratio'), '.3f'):>5} "
            f"{_f(geo.get('paper_energy_ratio'), '.3f'):>5} {_f(seg.get('accuracy'), '.3f'):>5} "
            f"{_f(seg.get('building_iou'), '.3f'):>5} {_f(seg.get('water_iou'), '.3f'):>5}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--styles", default=",".join(SYNTH_STYLES), help=f"comma list of {', '.join(SYNTH_STYLES)}")
    ap.add_argument("--seeds", default="7", help="comma list of seeds; every style is planned with every seed")
    ap.add_argument("--size", type=float, default=120.0, help="site edge, m")
    ap.add_argument("--utm", choices=("off", "alternate", "all"), default="alternate",
                    help="write sites in UTM coordinates (large offsets): off, every other site, all")
    ap.add_argument("--keep", help="state + sites + outputs folder to keep (default: a temporary one, deleted)")
    ap.add_argument("--json", help="write all figures here")
    ap.add_argument("--timeout", type=float, default=900.0, help="per-site plan timeout, s")
    args = ap.parse_args(argv)
    styles = [s for s in args.styles.split(",") if s]
    unknown = [s for s in styles if s not in SYNTH_STYLES]
    if unknown:
        ap.error(f"unknown styles {unknown}; choose from {', '.join(SYNTH_STYLES)}")
    seeds = [int(s) for s in args.seeds.split(",") if s]
    state = Path(args.keep).resolve() if args.keep else Path(tempfile.mkdtemp(prefix="bench-sites-"))
    (state / "sites").mkdir(parents=True, exist_ok=True)
    results: dict[str, dict] = {}
    print(f"state folder {state}; columns: plan time or exit status, mission files written, images, energy Wh, "
          "sorties, path, coverage building/min per building/ground/vegetation/water, models, min clearance of "
          f"views / legs to mesh.ply, legs < {LEG_CLEARANCE_MIN_M:g} m, views < d_safe, mission-file problems, "
          "images / calibrated energy / paper energy vs geometric, segmentation accuracy, building / water IoU")
    print(HEADER, flush=True)
    try:
        for i, (style, seed) in enumerate((s, e) for s in styles for e in seeds):
            name = f"{style}_s{seed}"
            utm = args.utm == "all" or (args.utm == "alternate" and i % 2 == 1)
            site_dir, out = state / "sites" / name, state / "out" / name
            rc, text, _ = run_cli(["synth", "--seed", str(seed), "--style", style, "--size", f"{args.size:g}",
                                   "--out", str(site_dir)] + (["--utm"] if utm else []), state, 300)
            r = {"style": style, "seed": seed, "utm": utm, "size_m": args.size, "synth": text.strip()}
            m = re.search(r"(\d+) buildings", text)
            r["gt_buildings"] = int(m.group(1)) if m else None
            if rc != 0:
                r.update(status=f"synth {rc}")
                results[name] = r
                print(f"{name:<20} synth failed: {text.strip()[-300:]}", flush=True)
                continue
            if out.exists():
                shutil.rmtree(out)
            rc, text, seconds = run_cli(["plan", str(site_dir), "--out", str(out), "--sites-dir", str(state / "sites"),
                                         "--artifacts", str(state / ".semplan" / "artifacts")], state, args.timeout)
            r.update(status=rc, plan_seconds=seconds, plan_log_tail=text.strip().splitlines()[-12:])
            try:
                r["figures"] = measure(site_dir, out)
            except Exception as exc:  # a measurement failure is a finding for this site, not the end of the run
                r["figures"] = {"measure_error": f"{type(exc).__name__}: {exc}"}
            results[name] = r
            print(row(name, r), flush=True)
            if rc != 0:
                print("   plan: " + " | ".join(r["plan_log_tail"][-3:]), flush=True)
            f = r["figures"]
            if f.get("measure_error"):
                print(f"   measure: {f['measure_error']}", flush=True)
            if f.get("mission_check", {}).get("problems"):
                print("   mission: " + "; ".join(f["mission_check"]["problems"][:4]), flush=True)
            if r["gt_buildings"] is not None and isinstance(f.get("buildings"), list) and len(f["buildings"]) != r["gt_buildings"]:
                print(f"   buildings: {len(f['buildings'])} modelled of {r['gt_buildings']} in the ground truth", flush=True)
    finally:
        if args.json:
            Path(args.json).write_text(json.dumps(results, indent=1, default=str))
            print(f"wrote {args.json}")
        if not args.keep:
            shutil.rmtree(state, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
