"""Benchmark of the synthetic generator and mesh I/O.

Times, as the median of several runs, with the peak of traced Python/numpy allocations (tracemalloc):
  - generate_site(1) (the 200 m demo site) and a >= 500k-face site (480 m);
  - write_site of the demo (binary PLY + site.toml) to a temp folder;
  - load_mesh of the bundled demo mesh and of the SUM tile.

Run: .venv/bin/python bench/bench_synthetic.py [--runs 3]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
import tracemalloc
from pathlib import Path

from semplan_ops.core.mesh_io import load_mesh
from semplan_ops.core.params import SynthParams
from semplan_ops.synthetic.generator import generate_site, write_site

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "data" / "sites" / "demo" / "mesh.ply"
SUM_TILE = ROOT.parent / "shared" / "data" / "external" / "sum_tiny_test_c.ply"
BIG = SynthParams(size_m=480.0, n_buildings=30, n_trees=230, n_water=3, n_roads=6, n_cars=30)


def measure(fn, runs: int):
    """(median seconds, peak traced MB, last result) of `runs` calls of fn()."""
    times, peaks, out = [], [], None
    for _ in range(runs):
        tracemalloc.start()
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
        peaks.append(tracemalloc.get_traced_memory()[1] / 2**20)
        tracemalloc.stop()
    return statistics.median(times), max(peaks), out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    args = ap.parse_args()
    rows = []
    t, mb, demo = measure(lambda: generate_site(1), args.runs)
    rows.append(("generate_site(1) 200 m demo", len(demo.faces), t, mb))
    t, mb, big = measure(lambda: generate_site(1, BIG), max(1, args.runs - 1))
    rows.append(("generate_site(1) 480 m", len(big.faces), t, mb))
    with tempfile.TemporaryDirectory() as tmp:
        t, mb, _ = measure(lambda: write_site(demo, Path(tmp) / "demo", "demo"), args.runs)
        rows.append(("write_site demo", len(demo.faces), t, mb))
    t, mb, m = measure(lambda: load_mesh(DEMO), args.runs)
    rows.append(("load_mesh demo (binary PLY)", len(m.faces), t, mb))
    if SUM_TILE.exists():
        t, mb, m = measure(lambda: load_mesh(SUM_TILE), args.runs)
        rows.append(("load_mesh SUM tile (ASCII PLY)", len(m.faces), t, mb))
    print(f"{'step':34s} {'faces':>8s} {'median s':>9s} {'peak MB':>8s}")
    for name, n, t, mb in rows:
        print(f"{name:34s} {n:8d} {t:9.2f} {mb:8.1f}")


if __name__ == "__main__":
    main()
