"""Benchmark of the synthetic generator and mesh I/O.

Times, as the median of several runs (without tracing), and the peak of traced Python/numpy allocations
(tracemalloc) in one extra run:
  - generate_site(1) (the 200 m demo site) and a >= 500k-face site (480 m);
  - every site style (SYNTH_STYLES) on a 200 m site, plain and randomised, over --seeds seeds (the median
    over seeds and runs; randomised sites draw their edge length, 0.5-2 m, so their face counts vary);
  - write_site of the demo (binary PLY + site.toml) to a temp folder;
  - load_mesh of the bundled demo mesh and of the SUM tile.

Run: .venv/bin/python bench/bench_synthetic.py [--runs 3] [--seeds 3]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
import tracemalloc
from pathlib import Path

from semplan_ops.core.mesh_io import load_mesh
from semplan_ops.core.params import SYNTH_STYLES, SynthParams
from semplan_ops.synthetic.generator import generate_site, write_site

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "data" / "sites" / "demo" / "mesh.ply"
SUM_TILE = ROOT.parent / "shared" / "data" / "external" / "sum_tiny_test_c.ply"
BIG = SynthParams(size_m=480.0, n_buildings=30, n_trees=230, n_water=3, n_roads=6, n_cars=30)


def measure(fn, runs: int):
    """(median seconds of `runs` untraced calls, peak traced MB of one more traced call, last result)."""
    times, out = [], None
    for _ in range(runs):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    tracemalloc.start()
    fn()
    peak = tracemalloc.get_traced_memory()[1] / 2**20
    tracemalloc.stop()
    return statistics.median(times), peak, out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--seeds", type=int, default=3, help="seeds per style")
    args = ap.parse_args()
    rows = []
    for style in SYNTH_STYLES:
        for randomise in (False, True):
            times, faces, peak = [], [], 0.0
            for seed in range(args.seeds):
                t, mb, s = measure(lambda: generate_site(seed, SynthParams(style=style, randomise=randomise)),
                                   args.runs)
                times.append(t)
                faces.append(len(s.faces))
                peak = max(peak, mb)
            name = f"style {style}{' randomised' if randomise else ''} 200 m"
            rows.append((name, int(statistics.median(faces)), statistics.median(times), peak))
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
    print(f"{'step':38s} {'faces':>8s} {'median s':>9s} {'peak MB':>8s}")
    for name, n, t, mb in rows:
        print(f"{name:38s} {n:8d} {t:9.2f} {mb:8.1f}")


if __name__ == "__main__":
    main()
