"""Benchmark of §3.4.1 non-building outlines and the target decomposition on the demo site.

Loads data/sites/demo/mesh.ply (its ground-truth labels stand in for the classifier's), runs the
plane segmentation once (helper stage, for context), then times as the median of several runs
  - `outlines.terrain_polygons` (alpha shape + Douglas–Peucker of every non-building segment),
  - `targets.photo_targets` on those polygons (no building models: Polyfit is benchmarked separately),
and prints counts per class / kind and the peak resident set size (resource.getrusage).

Run: .venv/bin/python bench/bench_targets.py [--runs 3]
"""

from __future__ import annotations

import argparse
import resource
import time
from pathlib import Path

import pandas as pd

from benchlib import peak_mb, timed_runs as timed
from semplan_ops.core.mesh_io import load_mesh
from semplan_ops.targets.outlines import terrain_polygons
from semplan_ops.core.params import TargetParams
from semplan_ops.segmentation.planes import segment_planes
from semplan_ops.targets.decomposition import photo_targets

DEMO = Path(__file__).resolve().parents[1] / "data" / "sites" / "demo" / "mesh.ply"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    args = ap.parse_args()
    params = TargetParams()

    mesh = load_mesh(DEMO)
    if mesh.gt_labels is None:
        raise SystemExit(f"{DEMO} has no per-face labels; this bench needs them in place of the classifier")
    t = time.perf_counter()
    segs = segment_planes(mesh.vertices, mesh.faces, mesh.face_colors)
    t_seg = time.perf_counter() - t
    table = segs.table()
    print(f"demo: {len(mesh.faces):,} faces, {len(table):,} plane segments (segmentation {t_seg:.2f} s)")

    med, all_t, polys = timed(lambda: terrain_polygons(mesh.vertices, mesh.faces, segs.face_segment, table,
                                                       mesh.gt_labels, params), args.runs)
    print(f"terrain_polygons: {med:.2f} s median of {args.runs} ({', '.join(f'{x:.2f}' for x in all_t)}) | "
          f"{len(polys):,} polygons from {polys.segment_id.nunique():,} segments | "
          f"area {polys.area_m2.sum():,.0f} m^2 | peak RSS {peak_mb():.0f} MB")
    print("  polygons per class:", polys["class"].value_counts().to_dict())
    print(f"  polygons < {params.point_target_max_area_m2} m^2: "
          f"{int((polys.area_m2 < params.point_target_max_area_m2).sum()):,}")

    med, all_t, targets = timed(lambda: photo_targets(pd.DataFrame(), polys, params), args.runs)
    print(f"photo_targets (terrain only): {med:.2f} s median of {args.runs} "
          f"({', '.join(f'{x:.2f}' for x in all_t)}) | {len(targets):,} targets | peak RSS {peak_mb():.0f} MB")
    print("  targets per class/kind:", targets.groupby(["class", "kind"]).size().to_dict())


if __name__ == "__main__":
    main()
