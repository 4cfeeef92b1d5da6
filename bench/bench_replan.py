"""Re-planning speed (issue 18): wall time of `semplan plan` (a fresh process, as a user runs it) after
each kind of change, beside a plan with nothing changed, median of --runs, and the assets each ran.

Kinds of change: [route] speed_m_s, [mission] fence_margin_m, [viewpoints] vegetation_multiplier
(a class multiplier), [segmentation] tau_d, and the mesh itself (one vertex moved 5 cm up). Each run
of a kind sets a new value (so every run re-plans); the no-change plan follows each changed plan.
The site (default: the bundled demo) is copied to a temporary folder with its own Dagster instance
and artifact store; the first, cold plan trains the semantic model and is reported on its own.

    python bench/bench_replan.py [--site data/sites/demo] [--runs 3] [--kinds route mission ...]
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

import numpy as np
import tomli_w

REPO = Path(__file__).resolve().parents[1]
STEP = re.compile(r"^  (\S+)\s+([0-9.]+) s  (ok|FAILED)$")

#: kind -> (section, key, values of successive runs)
PARAM_CHANGES = {
    "route": ("route", "speed_m_s", (5.5, 6.0, 6.5, 7.0, 4.5)),
    "mission": ("mission", "fence_margin_m", (25.0, 30.0, 35.0, 40.0, 45.0)),
    "class": ("viewpoints", "vegetation_multiplier", (2.5, 3.5, 4.0, 2.8, 3.2)),
    "segmentation": ("segmentation", "tau_d", (0.35, 0.4, 0.45, 0.3, 0.5)),
}


def set_key(toml: Path, section: str, key: str, value) -> None:
    data = tomllib.loads(toml.read_text()) if toml.exists() else {}
    data.setdefault(section, {})[key] = value
    toml.write_text(tomli_w.dumps(data))


def move_vertex(mesh: Path, run: int) -> None:
    """Move vertex `run` of a binary little-endian PLY with double x, y, z first 5 cm up, in place."""
    data = bytearray(mesh.read_bytes())
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode()
    if "binary_little_endian" not in header or "property double z" not in header:
        raise SystemExit(f"{mesh}: the mesh change needs a binary little-endian PLY with double coordinates")
    vertex_props = re.search(r"element vertex \d+\n((?:property [^\n]+\n)+)", header).group(1).splitlines()
    sizes = {"double": 8, "float": 4, "uchar": 1, "int": 4, "uint": 4, "short": 2, "ushort": 2, "char": 1}
    stride = sum(sizes[p.split()[1]] for p in vertex_props)
    at = end + run * stride + 16
    z = np.frombuffer(bytes(data[at:at + 8]), "<f8")[0] + 0.05
    data[at:at + 8] = np.float64(z).astype("<f8").tobytes()
    mesh.write_bytes(bytes(data))


def plan(work: Path, site: Path, env: dict) -> tuple[float, list[str], int]:
    """One `semplan plan` in a fresh process -> (wall s, assets and checks it ran, exit code)."""
    t = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "semplan_dag.cli", "plan", str(site), "--artifacts",
                           str(work / "artifacts"), "--out", str(work / "out")], cwd=work, env=env,
                          capture_output=True, text=True)
    wall = time.perf_counter() - t
    ran = [m.group(1) for line in proc.stdout.splitlines() if (m := STEP.match(line))]
    if proc.returncode:
        print(proc.stdout[-2000:], proc.stderr[-2000:], sep="\n", file=sys.stderr)
    return wall, ran, proc.returncode


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--site", default=str(REPO / "data" / "sites" / "demo"))
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--kinds", nargs="+", default=[*PARAM_CHANGES, "mesh"],
                        choices=[*PARAM_CHANGES, "mesh"])
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench_replan_") as tmp:
        work = Path(tmp)
        site = work / "sites" / Path(args.site).name
        shutil.copytree(args.site, site)
        env = {**os.environ, "DAGSTER_HOME": str(work / "dagster"), "SEMPLAN_STATE_DIR": str(work / "state"),
               "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep)}
        wall, ran, code = plan(work, site, env)
        print(f"cold plan (semantic model trained in it): {wall:.1f} s, {len(ran)} steps, exit {code}")
        if code:
            return 1
        rows = []
        nochange: list[float] = []
        for kind in args.kinds:
            times, assets = [], set()
            for run in range(args.runs):
                if kind == "mesh":
                    move_vertex(site / "mesh.ply", run)
                else:
                    section, key, values = PARAM_CHANGES[kind]
                    set_key(site / "site.toml", section, key, values[run % len(values)])
                wall, ran, code = plan(work, site, env)
                if code:
                    print(f"{kind}: plan failed (exit {code})", file=sys.stderr)
                    return 1
                times.append(wall)
                assets |= set(ran)
                wall0, ran0, code0 = plan(work, site, env)
                nochange.append(wall0)
                if ran0:
                    print(f"  note: the no-change plan after {kind} ran {ran0}")
            rows.append((kind, times, sorted(assets)))
        print(f"\n{'change':<14}{'median s':>9}{'min':>7}{'max':>7}  assets run")
        for kind, times, assets in rows:
            print(f"{kind:<14}{statistics.median(times):9.1f}{min(times):7.1f}{max(times):7.1f}  "
                  f"{len(assets)}: {', '.join(assets)}")
        print(f"{'no change':<14}{statistics.median(nochange):9.1f}{min(nochange):7.1f}{max(nochange):7.1f}  "
              f"(after each changed plan, {len(nochange)} runs)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
