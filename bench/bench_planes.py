"""Benchmark of §3.3.1 plane segmentation (`semplan_ops.segmentation.planes.segment_planes`).

Meshes: the bundled demo site (data/sites/demo/mesh.ply read with mesh_io.load_mesh) and a >= 500k-face
synthetic site (480 m x 480 m, semplan_ops.synthetic.generator.generate_site). Each mesh is measured in a fresh worker process with an empty
numba cache, so the first call gives the JIT compile time; then the median of 3 timed runs (compile
excluded) and the peak resident memory above the worker's baseline (arrays loaded, kernels compiled).
Single-threaded numba/BLAS. Run: `.venv/bin/python bench/bench_planes.py`.
"""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

RUNS = 3


def _rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def _worker(npz: str) -> None:
    from semplan_ops.core.params import SegmentationParams
    from semplan_ops.segmentation.planes import segment_planes

    data = np.load(npz)
    vertices, faces, colors = data["vertices"], data["faces"], data["face_colors"]
    params = SegmentationParams()
    t0 = time.perf_counter()
    segment_planes(vertices[:3], np.array([[0, 1, 2]]), colors[:1], params)
    compile_s = time.perf_counter() - t0
    base_mb = _rss_mb()
    times, seg = [], None
    for _ in range(RUNS):
        t0 = time.perf_counter()
        seg = segment_planes(vertices, faces, colors, params)
        times.append(time.perf_counter() - t0)
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    print(json.dumps({"faces": len(faces), "segments": seg.n_segments, "seconds": float(np.median(times)),
                      "all_seconds": times, "compile_s": compile_s, "base_mb": base_mb,
                      "peak_above_base_mb": peak_mb - base_mb,
                      "input_mb": (vertices.nbytes + faces.nbytes + colors.nbytes) / 2**20}))


def _measure(name: str, vertices, faces, colors, tmp: Path) -> dict:
    npz = tmp / f"{name}.npz"
    np.savez(npz, vertices=vertices, faces=faces, face_colors=colors)
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp / f"numba_{name}"), NUMBA_NUM_THREADS="1",
               OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")
    out = subprocess.run([sys.executable, __file__, "--worker", str(npz)], env=env, check=True,
                         capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    from semplan_ops.core.mesh_io import load_mesh
    from semplan_ops.core.params import SynthParams
    from semplan_ops.synthetic.generator import generate_site

    demo = load_mesh(Path(__file__).resolve().parents[1] / "data" / "sites" / "demo" / "mesh.ply")
    large = generate_site(1, SynthParams(size_m=480.0, n_buildings=30, n_trees=230, n_water=3, n_roads=6,
                                         n_cars=30))
    cases = [("demo (data/sites/demo)", demo), ("large (480 m synthetic)", large)]
    print(f"{'mesh':28s} {'faces':>8s} {'segments':>9s} {'median s':>9s} {'runs s':>22s} "
          f"{'compile s':>9s} {'peak MB':>8s} {'input MB':>8s}")
    with tempfile.TemporaryDirectory() as tmp:
        for i, (name, mesh) in enumerate(cases):
            r = _measure(f"case{i}", mesh.vertices, mesh.faces, mesh.face_colors, Path(tmp))
            runs = " ".join(f"{t:.2f}" for t in r["all_seconds"])
            print(f"{name:28s} {r['faces']:8d} {r['segments']:9d} {r['seconds']:9.2f} {runs:>22s} "
                  f"{r['compile_s']:9.1f} {r['peak_above_base_mb']:8.0f} {r['input_mb']:8.1f}")


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--worker":
        _worker(sys.argv[2])
    else:
        main()
