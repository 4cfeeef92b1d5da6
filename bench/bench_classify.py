"""Benchmark of §3.3.2: segment features + RF prediction + post-processing, and the model's quality.

Trains the default semantic model (ModelParams(): 200 trees, depth 50, balanced, synthetic tiles of
the default training seeds), then times, as the median of several runs,
  - on the demo site (data/sites/demo/mesh.ply) and on a >= 500k-face synthetic site:
    plane segmentation (helper stage, for context), features, prediction, post-processing;
and reports face-area-weighted accuracy / per-class IoU on the held-out synthetic seed
(ModelParams.heldout_seed) and on the real SUM tile ../shared/data/external/sum_tiny_test_c.ply.
Peak memory is the process's maximum resident set size (resource.getrusage).

Run: .venv/bin/python bench/bench_classify.py [--runs 3] [--big-size 460]
"""

from __future__ import annotations

import argparse
import resource
import time
from pathlib import Path

import numpy as np

from benchlib import peak_mb, timed
from semplan_ops.core.geometry import face_areas
from semplan_ops.segmentation.classify import (build_training_set, label_metrics, postprocess_labels,
                                  predict_face_labels, train_semantic_model, training_meshes)
from semplan_ops.segmentation.features import segment_features
from semplan_ops.core.mesh_io import load_mesh
from semplan_ops.core.params import ModelParams, SynthParams
from semplan_ops.segmentation.planes import segment_planes
from semplan_ops.synthetic.generator import generate_site

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "data" / "sites" / "demo" / "mesh.ply"
SUM_TILE = ROOT.parent / "shared" / "data" / "external" / "sum_tiny_test_c.ply"


def run_stage(name, vertices, faces, colors, model, runs, gt=None):
    t_seg, segs = timed(lambda: segment_planes(vertices, faces, colors), runs)
    table = segs.table()
    t_feat, feats = timed(lambda: segment_features(vertices, faces, colors, segs.face_segment, table), runs)
    t_pred, (face_labels, _, _) = timed(lambda: predict_face_labels(model, feats, segs.face_segment), runs)
    t_post, final = timed(lambda: postprocess_labels(vertices, faces, face_labels), runs)
    total = t_feat + t_pred + t_post
    print(f"{name}: {len(faces):,} faces, {len(table):,} segments | segmentation {t_seg:.2f} s | "
          f"features {t_feat:.2f} s | prediction {t_pred:.2f} s | post-processing {t_post:.2f} s | "
          f"features+prediction+post {total:.2f} s (median of {runs}) | peak RSS {peak_mb():.0f} MB")
    if gt is not None:
        areas = face_areas(vertices, faces)
        for label, pred in (("raw", face_labels), ("post-processed", final)):
            m = label_metrics(pred, gt, areas)
            ious = ", ".join(f"{c} {v['iou']:.3f} (P {v['precision'] or 0:.3f} R {v['recall'] or 0:.3f})"
                             for c, v in m["per_class"].items())
            print(f"  {label}: area-weighted accuracy {m['accuracy']:.4f}, mean IoU {m['mean_iou']:.3f}; IoU {ious}")
        print(f"  confusion (m^2, rows gt, cols pred, codes 0..4): {np.round(m['confusion_m2']).astype(int).tolist()}")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--big-size", type=float, default=460.0, help="side of the big synthetic site, m")
    args = ap.parse_args()

    params = ModelParams()
    t = time.perf_counter()
    tiles = training_meshes(params)
    ts = build_training_set(tiles)
    t_set = time.perf_counter() - t
    t = time.perf_counter()
    model = train_semantic_model(ts.X, ts.y, ts.sample_weight, params)
    t_fit = time.perf_counter() - t
    print(f"model: {len(tiles)} tiles ({', '.join(x.name for x in tiles)}), {len(ts.y):,} segments; "
          f"training set {t_set:.1f} s, fit {params.n_estimators} trees {t_fit:.1f} s")

    held = training_meshes(ModelParams(training_seeds=(params.heldout_seed,)), SynthParams())[0]
    run_stage(f"held-out synthetic seed {params.heldout_seed} (200 m)", held.vertices, held.faces,
              held.face_colors, model, 1, gt=held.face_labels)

    mesh = load_mesh(SUM_TILE)
    run_stage("SUM tiny_test_c (real, Helsinki)", mesh.vertices, mesh.faces, mesh.face_colors, model, args.runs,
              gt=mesh.gt_labels)

    if DEMO.exists():
        demo = load_mesh(DEMO)
        run_stage("demo site", demo.vertices, demo.faces, demo.face_colors, model, args.runs, gt=demo.gt_labels)
    else:
        print(f"demo site: {DEMO} not found, skipped")

    n_b = int(6 * (args.big_size / 200.0) ** 2)
    big = generate_site(7, SynthParams(size_m=args.big_size, n_buildings=n_b, n_trees=int(40 * (args.big_size / 200.0) ** 2),
                                       n_water=2, n_roads=4, n_cars=20))
    run_stage(f"big synthetic site ({args.big_size:g} m)", np.asarray(big.vertices, np.float64), big.faces,
              np.asarray(big.face_colors, np.float64), model, args.runs)


if __name__ == "__main__":
    main()
