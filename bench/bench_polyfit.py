"""Benchmark of §3.4.1 Polyfit building models: the whole stage on the demo site with its ground-truth
labels, per-building time and MILP sizes, and the model's distance to the true building surfaces.

Mesh: data/sites/demo/mesh.ply via mesh_io.load_mesh (synthetic seed 1; the true surfaces come from
regenerating that site with `generate_site(1)`, matched to each model by the nearest footprint centre).
Stage time is the median of --runs runs; peak memory is the process's maximum resident set size.

Run: .venv/bin/python bench/bench_polyfit.py [--runs 3]
"""

from __future__ import annotations

import argparse
import resource
import statistics
import time
from pathlib import Path

import numpy as np
import trimesh

from semplan_ops.core.labels import fold_sum_labels
from semplan_ops.core.mesh_io import load_mesh
from semplan_ops.core.params import TargetParams
from semplan_ops.targets.polyfit import model_mesh, reconstruct_buildings
from semplan_ops.synthetic.generator import generate_site

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "data" / "sites" / "demo" / "mesh.ply"


def peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def hausdorff(a: trimesh.Trimesh, b: trimesh.Trimesh, n: int = 3000) -> float:
    pa, _ = trimesh.sample.sample_surface_even(a, n, seed=1)
    pb, _ = trimesh.sample.sample_surface_even(b, n, seed=2)
    return max(np.abs(trimesh.proximity.closest_point(b, pa)[1]).max(),
               np.abs(trimesh.proximity.closest_point(a, pb)[1]).max())


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=3)
    args = ap.parse_args()
    params = TargetParams()
    site = generate_site(1)
    if DEMO.exists():
        mesh = load_mesh(DEMO)
        vertices, faces, labels = mesh.vertices, mesh.faces, mesh.gt_labels
        shift = mesh.origin  # the file holds generate_site(1)'s LOCAL coordinates; load_mesh re-centres
        source = f"{DEMO.relative_to(ROOT)} (origin {mesh.origin.round(3).tolist()})"
    else:
        vertices, faces, labels = site.vertices, site.faces, fold_sum_labels(site.labels)
        shift = np.zeros(3)
        source = "generate_site(1) (demo mesh not present)"
    print(f"site: {source}: {len(vertices)} vertices, {len(faces)} faces, "
          f"{int((labels == 3).sum())} building faces, {len(site.buildings)} true buildings")
    times = []
    for _ in range(args.runs):
        t0 = time.perf_counter()
        table, reports = reconstruct_buildings(vertices, faces, labels, params)
        times.append(time.perf_counter() - t0)
    print(f"whole stage: median {statistics.median(times):.2f} s over {args.runs} runs "
          f"(min {min(times):.2f}, max {max(times):.2f}); peak RSS {peak_mb():.0f} MB")
    print(f"{'id':>3} {'status':>7} {'points':>6} {'planes':>6} {'cands':>5} {'vars':>5} {'cons':>5} "
          f"{'faces':>5} {'sec':>5} {'H_m':>6}  kind / reason")
    truths = [trimesh.Trimesh(b.surface.vertices - shift, b.surface.faces) for b in site.buildings]
    centres = np.array([t.centroid[:2] for t in truths])
    for r in reports:
        b = r["building_id"]
        rows = table[table["building_id"] == b] if b >= 0 else table.iloc[:0]
        h, kind = float("nan"), ""
        if len(rows):
            model = trimesh.Trimesh(*model_mesh([np.asarray(v) for v in rows["vertices"]]))
            k = int(np.argmin(np.linalg.norm(centres - model.centroid[:2], axis=1)))
            h, kind = hausdorff(model, truths[k]), site.buildings[k].kind
        print(f"{b:>3} {r['status']:>7} {r['n_points']:>6} {r['n_planes']:>6} {r['n_candidates']:>5} "
              f"{r['milp_vars']:>5} {r['milp_constraints']:>5} {len(rows):>5} {r['seconds']:>5.2f} {h:>6.3f}  "
              f"{kind} {r['reason']}")


if __name__ == "__main__":
    main()
