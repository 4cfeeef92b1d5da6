"""Planning time and peak memory against face count (issue 18): synthetic sites of growing size
(`semplan synth` at 1 m edges, buildings and trees in proportion to the area) are each planned end to end
by `semplan plan` in a fresh process, with the semantic model already trained for the store (a small
warm-up site trains it first). Prints faces, wall time, CPU time and the peak resident memory of the
plan process (getrusage of the child), so the growth with face count is visible.

    python bench/bench_scale.py [--sizes 120 200 350 650] [--keep DIR]

Size 650 m gives ~1M faces (about 2.4 faces per m^2 at 1 m edges).
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from semplan_ops.core.params import SynthParams  # noqa: E402
from semplan_ops.synthetic.generator import synth_site_dir  # noqa: E402

FACES = re.compile(r"^element face (\d+)$", re.M)


def run(cmd: list[str], cwd: Path, env: dict) -> tuple[int, float, float, float, str]:
    """Run cmd -> (exit code, wall s, CPU s (user + sys), peak RSS MB, stdout + stderr)."""
    t = time.perf_counter()
    with tempfile.TemporaryFile("w+") as log:
        proc = subprocess.Popen(cmd, cwd=cwd, env=env, stdout=log, stderr=subprocess.STDOUT, text=True)
        _, status, usage = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - t
        proc.returncode = os.waitstatus_to_exitcode(status)
        log.seek(0)
        text = log.read()
    return proc.returncode, wall, usage.ru_utime + usage.ru_stime, usage.ru_maxrss / 1024.0, text


def faces_of(mesh: Path) -> int:
    with open(mesh, "rb") as fh:
        header = fh.read(4096).split(b"end_header")[0].decode(errors="replace")
    return int(FACES.search(header).group(1))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", type=float, nargs="+", default=[120.0, 200.0, 350.0, 650.0],
                        help="site edge lengths, m (650 m ~ 1M faces)")
    parser.add_argument("--keep", help="keep the work folder here (default: a temporary folder, removed)")
    args = parser.parse_args()
    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="bench_scale_"))
    work.mkdir(parents=True, exist_ok=True)
    env = {**os.environ, "DAGSTER_HOME": str(work / "dagster"),
           "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep)}
    semplan = [sys.executable, "-m", "semplan_dag.cli"]
    try:
        sizes = [80.0, *args.sizes]  # the first, small site trains the semantic model
        print(f"{'size m':>7}{'faces':>10}{'wall s':>9}{'cpu s':>8}{'peak MB':>9}  result")
        for i, size in enumerate(sizes):
            site = work / "sites" / f"scale{int(size)}"
            scale = (size / 200.0) ** 2  # the demo's density: 6 buildings and 40 trees on 200 m x 200 m
            synth_site_dir(100 + i, site, SynthParams(size_m=size, n_buildings=max(2, min(200, round(6 * scale))),
                                                     n_trees=max(5, min(5000, round(40 * scale))),
                                                     include_tower=size >= 200.0), name=site.name)
            code, wall, cpu, peak, text = run([*semplan, "plan", str(site), "--artifacts", str(work / "artifacts"),
                                               "--out", str(work / "out" / site.name)], work, env)
            last = [line for line in text.splitlines() if line.startswith("  images") or "error" in line]
            label = "model training + plan" if i == 0 else (last[0].strip() if last else f"exit {code}")
            print(f"{size:7.0f}{faces_of(site / 'mesh.ply'):10d}{wall:9.1f}{cpu:8.1f}{peak:9.0f}  {label}", flush=True)
            if code:
                print(text[-3000:])
    finally:
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
