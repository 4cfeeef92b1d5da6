"""Benchmark of §3.3.2: semantic segmentation of a 500k-face textured mesh, and the model's quality.

Trains the semantic model (ModelParams(): 200 trees, depth 50, balanced, one domain-randomised synthetic
tile per training seed, styles cycled; `--trees` / `--seeds` make it smaller), then
  - times, as the median of `--runs` runs, on a >= 500k-face synthetic site written as a textured PLY
    (an orthophoto atlas with per-face texcoord, as SUM tiles are): reading the mesh with its texture
    (load_mesh: parse + texture sampling), texture sampling alone, plane segmentation, features,
    prediction, post-processing, and the segmentation total (read + texture + planes + features +
    prediction + post-processing). Target: total <= 10 s for 500k faces;
  - reports face-area-weighted accuracy / per-class IoU on the held-out synthetic tiles (one per style,
    as in the semantic_model metadata), on further unseen tiles of every style (other seeds), and on the
    real SUM tile ../shared/data/external/sum_tiny_test_c.ply read with its texture atlas (never a
    training tile); the unseen and SUM tiles once more lifted by `--lift` m (another vertical datum, as a
    UTM site's altitude: the labels should not change).
Peak memory is the process's maximum resident set size (resource.getrusage).

Run: .venv/bin/python bench/bench_classify.py [--runs 3] [--big-size 470] [--trees 200] [--unseen 2]
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

import numpy as np
from PIL import Image

from benchlib import peak_mb, timed
from semplan_ops.core.geometry import face_areas
from semplan_ops.core.mesh_io import load_mesh
from semplan_ops.core.params import SYNTH_STYLES, ModelParams, SynthParams
from semplan_ops.core.texture import mip_pyramid, texture_face_colors
from semplan_ops.segmentation.classify import (LabelledTile, build_training_set, evaluate_tiles, heldout_tiles,
                                               postprocess_labels, predict_face_labels, save_model, synthetic_tile,
                                               train_semantic_model, training_meshes)
from semplan_ops.segmentation.features import segment_features
from semplan_ops.segmentation.planes import segment_planes
from semplan_ops.synthetic.generator import generate_site

ROOT = Path(__file__).resolve().parents[1]
SUM_TILE = next((p for p in (Path("/work/shared/data/external/sum_tiny_test_c.ply"),
                             ROOT.parent / "shared" / "data" / "external" / "sum_tiny_test_c.ply") if p.exists()),
                None)
ATLAS_PX = 4096


def _fmt(m: dict) -> str:
    ious = ", ".join(f"{c} {v['iou'] or 0:.3f}" for c, v in m["per_class"].items())
    return f"accuracy {m['accuracy']:.4f} (raw {m['raw_accuracy'] or 0:.4f}); IoU {ious}"


def textured_ply(site, folder: Path) -> Path:
    """Write `site` as a binary PLY with an orthophoto atlas (SUM layout: label, texcoord, texnumber): each face's corners get the
    (x, y) of its vertices scaled to [0, 1] as texcoord; the atlas holds the face colours splatted at
    their centroids (holes filled by the nearest texel)."""
    from scipy import ndimage

    v, f = np.asarray(site.vertices, np.float64), np.asarray(site.faces, np.int64)
    lo, span = v[:, :2].min(axis=0), float(np.ptp(v[:, :2], axis=0).max())
    uv = (v[:, :2] - lo) / span
    c = v[f].mean(axis=1)
    col = np.clip(((c[:, 0] - lo[0]) / span * ATLAS_PX).astype(int), 0, ATLAS_PX - 1)
    row = np.clip(((1.0 - (c[:, 1] - lo[1]) / span) * ATLAS_PX).astype(int), 0, ATLAS_PX - 1)
    img = np.zeros((ATLAS_PX, ATLAS_PX, 3), np.uint8)
    filled = np.zeros((ATLAS_PX, ATLAS_PX), bool)
    img[row, col] = np.clip(np.asarray(site.face_colors) * 255, 0, 255).astype(np.uint8)
    filled[row, col] = True
    _, (ii, jj) = ndimage.distance_transform_edt(~filled, return_indices=True)
    Image.fromarray(img[ii, jj]).save(folder / "atlas.jpg", quality=90)
    header = ("ply\nformat binary_little_endian 1.0\ncomment TextureFile atlas.jpg\n"
              f"element vertex {len(v)}\nproperty double x\nproperty double y\nproperty double z\n"
              f"element face {len(f)}\nproperty list uchar int vertex_indices\nproperty int label\n"
              "property list uchar float texcoord\nproperty int texnumber\nend_header\n")
    rec = np.empty(len(f), dtype=[("n", "u1"), ("idx", "<i4", (3,)), ("label", "<i4"), ("m", "u1"),
                                  ("uv", "<f4", (6,)), ("tex", "<i4")])
    rec["n"], rec["idx"], rec["label"], rec["m"], rec["tex"] = 3, f, site.labels, 6, 0
    rec["uv"] = uv[f].reshape(len(f), 6)
    path = folder / "big.ply"
    path.write_bytes(header.encode() + v.astype("<f8").tobytes() + rec.tobytes())
    return path


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--big-size", type=float, default=470.0, help="side of the big synthetic site, m")
    ap.add_argument("--trees", type=int, default=ModelParams().n_estimators)
    ap.add_argument("--seeds", type=int, default=len(ModelParams().training_seeds), help="training tiles")
    ap.add_argument("--unseen", type=int, default=2, help="further unseen tiles per style")
    ap.add_argument("--save-model", help="also write the trained model here (skops)")
    ap.add_argument("--lift", type=float, default=10.0,
                    help="also evaluate the unseen and SUM tiles shifted up by this, m (0 = skip)")
    args = ap.parse_args()

    base = ModelParams()
    params = dataclasses.replace(base, n_estimators=args.trees,
                                 training_seeds=tuple(base.training_seeds[0] + i for i in range(args.seeds)))
    t = time.perf_counter()
    tiles = training_meshes(params)
    ts = build_training_set(tiles)
    t_set = time.perf_counter() - t
    t = time.perf_counter()
    model = train_semantic_model(ts.X, ts.y, ts.sample_weight, params)
    t_fit = time.perf_counter() - t
    if args.save_model:
        save_model(model, args.save_model)
    print(f"model: {len(tiles)} randomised tiles ({', '.join(x.name for x in tiles)}), {len(ts.y):,} segments; "
          f"tiles + training set {t_set:.1f} s, fit {params.n_estimators} trees {t_fit:.1f} s")

    held = evaluate_tiles(model, heldout_tiles(params))
    for name, m in held["tiles"].items():
        print(f"  held-out {name}: {_fmt(m)}")
    print(f"held-out pooled: {_fmt(held['pooled'])}")
    unseen = [synthetic_tile(9500 + 10 * i + j, style, True) for i, style in enumerate(SYNTH_STYLES)
              for j in range(args.unseen)]
    if unseen:
        ev = evaluate_tiles(model, unseen)
        for name, m in ev["tiles"].items():
            print(f"  unseen {name}: {_fmt(m)}")
        print(f"unseen pooled: {_fmt(ev['pooled'])}")
        with_water = [m["per_class"]["water"]["iou"] for m in ev["tiles"].values()
                      if m["per_class"].get("water", {}).get("gt_area_m2", 0) > 0]
        accs = [m["accuracy"] for m in ev["tiles"].values()]
        builds = [m["per_class"]["building"]["iou"] for m in ev["tiles"].values() if "building" in m["per_class"]]
        print(f"unseen per tile: accuracy min {min(accs):.4f}, building IoU min {min(builds):.4f}, "
              f"water IoU min {min(with_water or [0]):.4f} / median {np.median(with_water or [0]):.4f} "
              f"over {len(with_water)} tiles with water")

    if unseen and args.lift:
        # the same tiles at another altitude (a UTM site carries its height above the datum): labels must not move
        ev = evaluate_tiles(model, [dataclasses.replace(t, vertices=t.vertices + [0.0, 0.0, args.lift]) for t in unseen])
        accs = [m["accuracy"] for m in ev["tiles"].values()]
        builds = [m["per_class"]["building"]["iou"] for m in ev["tiles"].values() if "building" in m["per_class"]]
        print(f"unseen lifted by {args.lift:g} m: pooled {_fmt(ev['pooled'])}; per tile accuracy min {min(accs):.4f}, "
              f"building IoU min {min(builds):.4f}")

    if SUM_TILE is not None:
        mesh = load_mesh(SUM_TILE)
        tile = LabelledTile("sum", mesh.vertices, mesh.faces, np.asarray(mesh.face_colors, np.float64), mesh.gt_labels)
        m = evaluate_tiles(model, [tile])["pooled"]
        print(f"SUM tiny_test_c (real, Helsinki; colours: {mesh.colour_source}): {_fmt(m)}")
        if args.lift:
            m = evaluate_tiles(model, [dataclasses.replace(tile, vertices=tile.vertices + [0.0, 0.0, args.lift])])["pooled"]
            print(f"SUM tiny_test_c lifted by {args.lift:g} m: {_fmt(m)}")
    else:
        print("SUM tile not found, skipped")

    n_b = int(6 * (args.big_size / 200.0) ** 2)
    big = generate_site(7, SynthParams(size_m=args.big_size, n_buildings=n_b, n_trees=int(40 * (args.big_size / 200.0) ** 2),
                                       n_water=2, n_roads=4, n_cars=20))
    with tempfile.TemporaryDirectory() as tmp:
        path = textured_ply(big, Path(tmp))
        t_load, mesh = timed(lambda: load_mesh(path), args.runs)
        pyramid = mip_pyramid(Image.open(Path(tmp) / "atlas.jpg"))
        corner_uv = ((mesh.vertices[mesh.faces][:, :, :2] + mesh.origin[:2] -
                      np.asarray(big.vertices)[:, :2].min(axis=0)) / float(np.ptp(np.asarray(big.vertices)[:, :2], axis=0).max()))
        t_tex, _ = timed(lambda: texture_face_colors(corner_uv, np.zeros(len(mesh.faces), np.int64), [pyramid]), args.runs)
    v, f, colors = mesh.vertices, mesh.faces, np.asarray(mesh.face_colors, np.float64)
    t_seg, segs = timed(lambda: segment_planes(v, f, colors), args.runs)
    table = segs.table()
    t_feat, feats = timed(lambda: segment_features(v, f, colors, segs.face_segment, table), args.runs)
    t_pred, (labels, _, _) = timed(lambda: predict_face_labels(model, feats, segs.face_segment), args.runs)
    t_post, final = timed(lambda: postprocess_labels(v, f, labels), args.runs)
    total = t_load + t_seg + t_feat + t_pred + t_post
    areas = face_areas(v, f)
    acc = float(areas[final == mesh.gt_labels].sum() / areas[mesh.gt_labels > 0].sum())
    print(f"big textured site ({args.big_size:g} m): {len(f):,} faces, {len(table):,} segments, colours "
          f"{mesh.colour_source} | read + texture {t_load:.2f} s (texture sampling alone {t_tex:.2f} s) | "
          f"planes {t_seg:.2f} s | features {t_feat:.2f} s | prediction {t_pred:.2f} s | post-processing "
          f"{t_post:.2f} s | SEGMENTATION TOTAL {total:.2f} s for {len(f) / 1e3:.0f}k faces (target <= 10 s; "
          f"median of {args.runs}) | accuracy {acc:.4f} | peak RSS {peak_mb():.0f} MB")


if __name__ == "__main__":
    main()
