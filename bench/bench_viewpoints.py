"""Benchmark of the viewpoint stage: reconstructability evaluation rate (sample-view pairs/s) beside
open3d's raw ray-casting rate (rays/s) on the same machine and run, and the stage time on the demo site.

Photo targets: the real `photo_targets` of the demo site when a table is given (--targets file.parquet,
LOCAL frame of `mesh_io.load_mesh(--mesh)`, which is then the proxy mesh for visibility); otherwise they are made from the synthetic demo site's ground truth (seed 1, = data/sites/demo): every
planar facet of each true building surface -> `targets.building_targets` (surfaces + crease lines), plus
ground surface targets on 25 m tiles (building footprints cut out) and 300 vegetation point targets
(centroids of random canopy faces, 0.8 m^2 each) for the greedy selection. The proxy mesh for visibility is the demo mesh itself (generator output, LOCAL frame).

    .venv/bin/python bench/bench_viewpoints.py [--runs 3] [--targets photo_targets.parquet [--mesh mesh.ply]]
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import pandas as pd
import shapely

from benchlib import peak_mb, timed
from semplan_ops.core.mesh_io import load_mesh
from semplan_ops.core.params import CameraParams, ViewpointParams
from semplan_ops.viewpoints.reconstructability import MeshRaycaster, reconstructability, visibility
from semplan_ops.synthetic.generator import generate_site
from semplan_ops.targets.decomposition import building_targets
from semplan_ops.core.geometry import plane_axes
from semplan_ops.viewpoints.camera import plane_view_pose
from semplan_ops.viewpoints.coverage import class_d_max, polygon_samples
from semplan_ops.viewpoints.strips import class_viewpoints, merge_viewpoints


def facet_polygons(site) -> pd.DataFrame:
    """Planar facets of the true building surfaces as a Polyfit-like table (CCW seen from outside)."""
    rows = []
    for bid, b in enumerate(site.buildings):
        mesh = b.surface
        groups = [list(f) for f in mesh.facets]
        covered = np.zeros(len(mesh.faces), dtype=bool)
        for g in groups:
            covered[g] = True
        groups += [[i] for i in np.flatnonzero(~covered & (mesh.area_faces > 1e-6))]
        for fid, g in enumerate(groups):
            n = (mesh.face_normals[g] * mesh.area_faces[g, None]).sum(axis=0)
            if np.linalg.norm(n) < 1e-9:
                continue
            n /= np.linalg.norm(n)
            e1, e2 = plane_axes(n)
            tri = mesh.vertices[mesh.faces[g]]
            o = tri[0, 0]
            uv = np.stack([(tri - o) @ e1, (tri - o) @ e2], axis=-1)
            poly = shapely.union_all(shapely.polygons(uv)).buffer(0)
            if poly.geom_type != "Polygon":
                poly = max(shapely.get_parts(poly), key=lambda p: p.area)
            poly = shapely.orient_polygons(poly.simplify(1e-6))
            ring = np.asarray(poly.exterior.coords)[:-1]
            xyz = o + ring[:, :1] * e1 + ring[:, 1:2] * e2 + ((tri.reshape(-1, 3) - o) @ n).mean() * n
            rows.append(dict(building_id=bid, face_id=len(rows), vertices=xyz.tolist(), nx=n[0], ny=n[1], nz=n[2],
                             area=float(poly.area)))
    return pd.DataFrame(rows)


def ground_targets(site, rc: MeshRaycaster, tile=25.0) -> pd.DataFrame:
    x0, y0, x1, y1 = site.bounds
    feet = shapely.union_all([b.footprint.buffer(0.5) for b in site.buildings])
    rows = []
    for x in np.arange(x0, x1, tile):
        for y in np.arange(y0, y1, tile):
            cell = shapely.box(x, y, x + tile, y + tile).difference(feet)
            z = 200.0 - rc.first_hit_distance([[x + tile / 2, y + tile / 2, 200.0]], [[0, 0, -1.0]])[0]
            for part in shapely.get_parts(cell):
                if part.area < 1.0:
                    continue
                p3 = shapely.force_3d(part, z)
                rows.append(dict(kind="surface", geometry=shapely.to_wkb(p3), nx=0.0, ny=0.0, nz=1.0,
                                 area_m2=float(part.area), length_m=0.0, building_id=-1, **{"class": "ground"}))
    return pd.DataFrame(rows)


def vegetation_points(site, n=300, seed=0) -> pd.DataFrame:
    rng = np.random.default_rng(seed)
    faces = np.flatnonzero(site.labels == 2)
    pick = rng.choice(faces, size=min(n, len(faces)), replace=False)
    tri = site.vertices[site.faces[pick]]
    c = tri.mean(axis=1)
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    nrm[nrm[:, 2] < 0] *= -1
    return pd.DataFrame({"kind": "point", "class": "vegetation", "geometry": shapely.to_wkb(shapely.points(c)),
                         "nx": nrm[:, 0], "ny": nrm[:, 1], "nz": nrm[:, 2], "area_m2": 0.8, "length_m": 0.0,
                         "building_id": -1})


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--targets", default="")
    ap.add_argument("--mesh", default="data/sites/demo/mesh.ply")
    args = ap.parse_args()
    params, camera = ViewpointParams(), CameraParams()
    site = generate_site(1)
    if args.targets:
        mesh = load_mesh(args.mesh)
        rc = MeshRaycaster(mesh.vertices, mesh.faces)
        print(f"proxy mesh {args.mesh}: {len(mesh.faces)} faces")
    else:
        rc = MeshRaycaster(site.vertices, site.faces)
        print(f"demo mesh (generator, seed 1): {len(site.faces)} faces, {len(site.buildings)} buildings")

    # Raw engine rate: 2M rays from 60 m above the site to random ground points.
    rng = np.random.default_rng(0)
    n = 2_000_000
    a = np.column_stack([rng.uniform(-100, 100, (n, 2)), np.full(n, 60.0)])
    b = np.column_stack([rng.uniform(-100, 100, (n, 2)), np.zeros(n)])
    d = (b - a) / np.linalg.norm(b - a, axis=1, keepdims=True)
    t_hit, _ = timed(lambda: rc.first_hit_distance(a, d), args.runs)
    t_occ, _ = timed(lambda: rc.occluded(a, b), args.runs)
    print(f"open3d first hit: {n / t_hit / 1e6:.2f} M rays/s; occlusion test: {n / t_occ / 1e6:.2f} M rays/s")

    if args.targets:
        targets = pd.read_parquet(args.targets)
        source = args.targets
    else:
        bt = building_targets(facet_polygons(site))
        gt = ground_targets(site, rc)
        targets = pd.concat([bt, gt, vegetation_points(site)], ignore_index=True)
        targets["target_id"] = np.arange(len(targets), dtype=np.int64)
        targets = targets[["target_id", "kind", "class", "geometry", "nx", "ny", "nz", "area_m2", "length_m",
                           "building_id"]]
        source = "synthetic demo ground truth (building facets, 25 m ground tiles, canopy points)"
    print(f"targets: {source}: {targets.groupby(['class', 'kind']).size().to_dict()}")

    t_strips, tables = timed(lambda: {c: class_viewpoints(targets, c, params, camera) for c in params.classes},
                             args.runs)
    merge_viewpoints(tables, targets.iloc[:0], rc, params, camera)  # loads the numba cache
    t_merge, (views, summary) = timed(lambda: merge_viewpoints(tables, targets, rc, params, camera), args.runs)
    print(f"strip tables: {t_strips:.3f} s ({sum(len(t) for t in tables.values())} views); "
          f"merge + point greedy + summary (H of all surface samples): {t_merge:.2f} s")

    # Reconstructability evaluation rate on the summary's building samples with all views.
    surf = targets[(targets["kind"] == "surface") & (targets["class"] == "building")]
    pts, nrm = [], []
    for g, nn in zip(shapely.from_wkb(surf["geometry"].to_numpy()), surf[["nx", "ny", "nz"]].to_numpy()):
        if plane_view_pose(nn, camera, params.nadir_tolerance_deg)[4]:
            p = polygon_samples(g, nn, 1.0)
            pts.append(p)
            nrm.append(np.broadcast_to(nn, p.shape))
    pts, nrm = np.vstack(pts), np.vstack(nrm)
    dmax = class_d_max(np.full(len(pts), "building"), params)
    pos = views[["x", "y", "z"]].to_numpy()
    pitch, yaw = views["pitch_deg"].to_numpy(), views["yaw_deg"].to_numpy()
    t_vis, vis = timed(lambda: visibility(pts, nrm, pos, pitch, yaw, rc, camera, dmax, params.ray_offset_m),
                       args.runs)
    t_geo, cand = timed(lambda: visibility(pts, nrm, pos, pitch, yaw, None, camera, dmax), args.runs)
    t_h, h = timed(lambda: reconstructability(pts, nrm, pos, vis, dmax), args.runs)
    k = np.diff(vis.indptr)
    n_pairs = int((k * (k - 1) // 2).sum())
    print(f"building samples {len(pts)} x views {len(pos)}: {cand.nnz} pairs in range/frustum/front "
          f"(rays cast), {vis.nnz} visible; geometry part {t_geo:.3f} s, ray part {t_vis - t_geo:.3f} s "
          f"-> {cand.nnz / max(t_vis - t_geo, 1e-9) / 1e6:.2f} M rays/s inside the stage")
    print(f"visibility (KD-tree + frustum + ray cast): {t_vis:.3f} s; H: {t_h:.4f} s over {n_pairs} view pairs "
          f"-> {cand.nnz / (t_vis + t_h) / 1e6:.2f} M sample-view pairs/s end to end, "
          f"{n_pairs / t_h / 1e6:.1f} M pair contributions/s")
    print(f"building samples with H >= {params.h_threshold}: {np.mean(h >= params.h_threshold):.3f}")
    print(json.dumps(summary, indent=1, default=str))
    print(f"peak RSS {peak_mb():.0f} MB")


if __name__ == "__main__":
    main()
