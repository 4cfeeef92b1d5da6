"""Benchmark of the coverage closure (issue 14) on varied sites: per site the buildings (model kind,
closure coverage per building before -> after), the building coverage before -> after (targets, and the
evaluator's samples of the building faces: "mesh"), the vegetation coverage on the evaluator's samples of the
vegetation faces before -> after, views added, the
smallest distance of an added view to the mesh itself (open3d, not the shell; >= d_safe expected) and the
closure stage time (median of --runs).

The plan up to the sky-view step is made with semplan_ops directly, with the mesh's ground-truth labels
as the segmentation (the closure's input does not depend on the classifier): plane segments -> terrain
polygons, Polyfit (or fallback) building models -> photo targets -> strips (building strips with the
safety shell's floor) -> merged views -> safety shell -> sky view -> `close_coverage`.

Sites: the bundled demo, generated sites (`generate_site`; `gen1e0.8` = seed 1 with 0.8 m edges, ~150k
faces), site folders (e.g. from `semplan synth --style courtyard|street|campus|riverside`), and the hard 2.5D scenes of tests/ops/hard_scenes.py
(courtyard block + small gable house, a street canyon, a hillside).

    .venv/bin/python bench/bench_closure.py [--runs 3] [--sites demo,gen1,courtyard,...,SITE_DIR]

(a SITE_DIR is a folder with mesh.ply carrying ground-truth labels, e.g. from `semplan synth --style`).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import open3d as o3d
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "ops"))

from hard_scenes import courtyard_scene, hillside_scene, street_scene  # noqa: E402
from semplan_ops.core.labels import PHOTO_CLASSES, fold_sum_labels  # noqa: E402
from semplan_ops.core.params import PlanParams  # noqa: E402
from semplan_ops.safety.shell import ShellCollider, adjust_viewpoints, build_dsm_shell  # noqa: E402
from semplan_ops.safety.skyview import raise_low_views  # noqa: E402
from semplan_ops.segmentation.planes import segment_planes  # noqa: E402
from semplan_ops.targets.decomposition import photo_targets  # noqa: E402
from semplan_ops.targets.outlines import terrain_polygons  # noqa: E402
from semplan_ops.targets.polyfit import building_summary, reconstruct_buildings  # noqa: E402
from semplan_ops.viewpoints.closure import close_coverage, mesh_class_samples  # noqa: E402
from semplan_ops.viewpoints.reconstructability import MeshRaycaster  # noqa: E402
from semplan_ops.viewpoints.strips import class_viewpoints, merge_viewpoints  # noqa: E402


def load(name: str):
    """(vertices, faces, face_colors, planner labels) of a named site."""
    if name == "demo" or Path(name).is_dir():
        from semplan_ops.core.mesh_io import load_mesh

        m = load_mesh(ROOT / "data" / "sites" / "demo" / "mesh.ply" if name == "demo" else Path(name) / "mesh.ply")
        return m.vertices, m.faces, m.face_colors, fold_sum_labels(m.gt_labels)
    if name.startswith("gen"):
        # gen<seed> or gen<seed>e<edge_m> (a finer mesh: edge 0.8 m gives ~150k faces)
        from semplan_ops.core.params import SynthParams
        from semplan_ops.synthetic.generator import generate_site

        seed, _, edge = name[3:].partition("e")
        s = generate_site(int(seed), SynthParams(edge_m=float(edge)) if edge else SynthParams())
        return s.vertices, s.faces, s.face_colors, fold_sum_labels(s.labels)
    v, f, lab = {"courtyard": courtyard_scene, "street": street_scene, "hillside": hillside_scene}[name]()
    colors = np.where((lab == 3)[:, None], [0.6, 0.5, 0.45], [0.35, 0.4, 0.3])
    return v, f, colors, lab


def plan_until_skyview(v, f, colors, lab, p: PlanParams):
    seg = segment_planes(v, f, colors, p.segmentation)
    terrain = terrain_polygons(v, f, seg.face_segment, seg.table(), lab, p.targets)
    bp, _ = reconstruct_buildings(v, f, lab, p.targets)
    tg = photo_targets(bp, terrain, p.targets)
    rc = MeshRaycaster(v, f)
    tables = {c: class_viewpoints(tg, c, p.viewpoints, p.camera, p.safety if c == "building" else None)
              for c in p.viewpoints.classes}
    views, _ = merge_viewpoints(tables, tg, rc, p.viewpoints, p.camera)
    col = ShellCollider(build_dsm_shell(v, f, p.safety.cell_size_m))
    safe = adjust_viewpoints(views, col, p.safety)
    kept = safe[safe["safety_status"] != "dropped"].reset_index(drop=True)
    heights = {}
    for b, g in bp.groupby("building_id"):
        z = np.concatenate([np.asarray(np.stack(x))[:, 2] for x in g["vertices"]])
        heights[int(b)] = (float(z.min()), float(z.max()))
    hb = pd.DataFrame({"building_id": list(heights), "base_z": [a for a, _ in heights.values()],
                       "top_z": [b for _, b in heights.values()]})
    final = raise_low_views(kept, hb, rc, col, p.skyview, p.safety)
    return bp, tg, rc, col, safe, final, heights


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--sites", default="demo,gen1,gen2,courtyard,street,hillside")
    args = ap.parse_args()
    p = PlanParams()
    print(f"{'site':<10} {'faces':>7} {'views':>6} {'dropped':>7} {'bld cov before->after':>22} {'added':>6} "
          f"{'clr m':>5} {'closure s':>9}  buildings (model: coverage before->after)")
    for name in args.sites.split(","):
        v, f, colors, lab = load(name)
        t0 = time.perf_counter()
        bp, tg, rc, col, safe, final_in, heights = plan_until_skyview(v, f, colors, lab, p)
        prep = time.perf_counter() - t0
        times, out = [], None
        for _ in range(args.runs):
            t = time.perf_counter()
            out = close_coverage(final_in, tg, rc, col, heights, p.closure, p.viewpoints, p.camera, p.safety, p.skyview,
                                 mesh_class_samples(v, f, lab, p.report.samples_per_m2,
                                                    [c for c in PHOTO_CLASSES if p.closure.mesh_target(c) > 0]))
            times.append(time.perf_counter() - t)
        final, patches, s = out
        cb, ca = s["coverage_before"].get("building", float("nan")), s["coverage_after"].get("building", float("nan"))
        mb, ma = s["mesh_coverage_before"].get("building", float("nan")), s["mesh_coverage_after"].get("building", float("nan"))
        vb, va = (s["mesh_coverage_before"].get("vegetation", float("nan")),
                  s["mesh_coverage_after"].get("vegetation", float("nan")))
        terrain = {c: f"{s['coverage_before'][c]:.2f}->{s['coverage_after'][c]:.2f}" for c in s["coverage_after"] if c != "building"}
        models = {b["building_id"]: b["model"] for b in building_summary(bp)}
        per = ", ".join(f"{b}:{models.get(b, '?')}:{s['building_coverage_before'][b]:.2f}->{c:.2f}"
                        for b, c in s["building_coverage_after"].items())
        added = final.loc[final["closure_patch"] >= 0, ["x", "y", "z"]].to_numpy(np.float32)
        clr = rc.scene.compute_distance(o3d.core.Tensor(added)).numpy().min() if len(added) else float("nan")
        dropped = int((safe["safety_status"] == "dropped").sum())
        open_ = patches[(patches["status"] == "open") & (patches["reason"] != "target met")] if len(patches) else patches
        reasons = open_["reason"].value_counts().to_dict() if len(open_) else {}
        print(f"{Path(name).name:<10} {len(f):>7} {len(final_in):>6} {dropped:>7} {cb:>10.3f} -> {ca:<9.3f} "
              f"{sum(s['views_added'].values()):>6} {clr:>5.2f} {statistics.median(times):>9.2f}  mesh {mb:.3f}->{ma:.3f}  "
              f"vegetation mesh {vb:.3f}->{va:.3f}  "
              f"{per}  open {reasons}  "
              f"terrain {terrain} (plan to sky view {prep:.0f} s; added by class {s['views_added']})", flush=True)


if __name__ == "__main__":
    main()
