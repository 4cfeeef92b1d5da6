"""Benchmark of §3.5: DSM shell build, viewpoint adjustment and sky-view ratios on the demo mesh.

Views are placed 15 m out along the normals of area-weighted random mesh faces (facades, roofs and
terrain), which is what the viewpoint stage produces to first order. Prints the median of several
runs, and peak traced memory (tracemalloc) and process max RSS.

    .venv/bin/python bench/bench_safety.py [--runs 3] [--views 1000]
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import time
import tracemalloc
from pathlib import Path

import numpy as np
import pandas as pd

from semplan_ops.viewpoints.camera import pitch_yaw_from_direction
from semplan_ops.core.params import SafetyParams, SkyViewParams
from semplan_ops.viewpoints.reconstructability import MeshRaycaster
from semplan_ops.safety.shell import ShellCollider, adjust_viewpoints, build_dsm_shell
from semplan_ops.safety.skyview import HeightBound, sky_view_ratio

DEMO = Path(__file__).resolve().parents[1] / "data" / "sites" / "demo" / "mesh.ply"


def load_site():
    """(vertices, faces, name): the demo mesh if present, else synthetic site 1."""
    if DEMO.exists():
        from semplan_ops.core.mesh_io import load_mesh

        mesh = load_mesh(DEMO)
        return mesh.vertices, mesh.faces, str(DEMO.relative_to(DEMO.parents[3]))
    from semplan_ops.synthetic.generator import generate_site

    site = generate_site(1)
    return site.vertices, site.faces, "synthetic.generate_site(1)"


def make_views(vertices, faces, n, seed=0, distance=15.0) -> pd.DataFrame:
    """n views 15 m out along the normals of area-weighted random faces, aimed at the face centroids."""
    tri = vertices[faces]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = np.linalg.norm(normal, axis=1)
    keep = area > 0
    rng = np.random.default_rng(seed)
    pick = rng.choice(np.flatnonzero(keep), n, p=area[keep] / area[keep].sum())
    sample = tri[pick].mean(axis=1)
    nrm = normal[pick] / area[pick, None]
    nrm[nrm[:, 2] < 0] *= -1
    pos = sample + distance * nrm
    pitch, yaw = pitch_yaw_from_direction(sample - pos)
    return pd.DataFrame({"view_id": np.arange(n), "x": pos[:, 0], "y": pos[:, 1], "z": pos[:, 2],
                         "pitch_deg": pitch, "yaw_deg": yaw, "target_x": sample[:, 0],
                         "target_y": sample[:, 1], "target_z": sample[:, 2], "target_nx": nrm[:, 0],
                         "target_ny": nrm[:, 1], "target_nz": nrm[:, 2], "distance_m": distance})


def timed(fn, runs):
    """(median seconds, peak traced MiB, last result) over `runs` calls."""
    times, peaks, result = [], [], None
    for _ in range(runs):
        tracemalloc.start()
        t0 = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t0)
        peaks.append(tracemalloc.get_traced_memory()[1] / 2 ** 20)
        tracemalloc.stop()
    return statistics.median(times), max(peaks), result


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--views", type=int, default=1000)
    args = ap.parse_args()
    vertices, faces, name = load_site()
    extent = vertices.max(axis=0) - vertices.min(axis=0)
    print(f"site: {name}: {len(vertices)} vertices, {len(faces)} faces, extent "
          f"{extent[0]:.0f} x {extent[1]:.0f} x {extent[2]:.0f} m")
    safety, sky = SafetyParams(), SkyViewParams()
    raycaster = MeshRaycaster(vertices, faces)
    for cell in (1.0, 0.5):
        t, mem, shell = timed(lambda: build_dsm_shell(vertices, faces, cell, raycaster), args.runs)
        print(f"shell build, {cell} m cells ({shell.shape[0]} x {shell.shape[1]}): {t:.3f} s, peak {mem:.0f} MiB")
    shell = build_dsm_shell(vertices, faces, safety.cell_size_m, raycaster)
    t, _, collider = timed(lambda: ShellCollider(shell), args.runs)
    print(f"fcl manager of {collider.n_boxes} boxes: {t:.3f} s")
    views = make_views(vertices, faces, args.views)
    t, mem, adjusted = timed(lambda: adjust_viewpoints(views, collider, safety), args.runs)
    counts = adjusted.safety_status.value_counts().to_dict()
    print(f"adjust_viewpoints, {len(views)} views: {t:.3f} s = {t * 1000 / len(views):.3f} s per 1,000 views, "
          f"peak {mem:.0f} MiB; {counts}")
    pos = views[["x", "y", "z"]].to_numpy()
    t, _, _ = timed(lambda: collider.boxes_collide(pos, safety.d_safe, backend="fcl"), 1)
    print(f"  (fcl box queries for the same views: {t * 1000 / len(views):.3f} s per 1,000)")
    t, _, bound = timed(lambda: HeightBound.from_mesh(vertices, faces), args.runs)
    print(f"HeightBound {bound.top.shape[0]} x {bound.top.shape[1]} ({bound.cell_size:.2f} m cells): {t:.3f} s")
    for label, hb in (("all rays", None), ("with HeightBound", bound)):
        cpu0 = time.process_time()
        t, mem, ratios = timed(lambda: sky_view_ratio(raycaster, pos, sky.resolution_px, hb), args.runs)
        cpu = (time.process_time() - cpu0) / args.runs
        print(f"sky_view_ratio ({label}), {len(pos)} views at {sky.resolution_px} px: {t:.3f} s wall = "
              f"{t * 1000 / len(pos):.3f} s per 1,000 views (target <= 5 s), CPU {cpu * 1000 / len(pos):.3f} s "
              f"per 1,000 (all threads), peak {mem:.0f} MiB; ratio median {np.median(ratios):.3f}, "
              f"{np.mean(ratios < sky.min_ratio):.1%} below {sky.min_ratio}")
    print(f"load average during the run: {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    print(f"max RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB")


if __name__ == "__main__":
    main()
