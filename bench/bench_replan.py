"""Re-planning speed (issue 18): wall time of `semplan plan` (a fresh process, as a user runs it) after
each kind of change, beside a plan with nothing changed, median of --runs, and the assets each ran.

Kinds of change: [route] speed_m_s, [mission] fence_margin_m, [viewpoints] vegetation_multiplier
(a class multiplier), [segmentation] tau_d, and the mesh itself (one vertex moved 5 cm up). Each run
of a kind sets a new value (so every run re-plans); the no-change plan follows each changed plan.
The site (default: the bundled demo) is copied to a temporary folder with its own Dagster instance
and artifact store; the first, cold plan trains the semantic model and is reported on its own. Then
--cold-runs plans of a copy of the site under a new name (a fresh partition of the same store: a cold
plan with the semantic model already trained).

Plans after the first run in the warm planning worker the first one starts (`semplan_dag.worker`), as
they do for a user; the bench waits for it to listen before the timed plans, and stops it at the end.
The CPU column is then the command's own, not the plan's. --no-worker plans every time in its own
process (SEMPLAN_WORKER=0).

--code runs another checkout's code (e.g. main, to compare in the same session); --store starts from a
copy of a work folder kept by --keep (its instance, artifacts and site: no training plan).

    python bench/bench_replan.py [--site data/sites/demo] [--runs 3] [--kinds route mission ...]
                                 [--cold-runs 1] [--code /work/main] [--store DIR] [--keep DIR]
                                 [--no-worker]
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


def plan(work: Path, site: Path, env: dict) -> tuple[float, float, list[str], int]:
    """One `semplan plan` in a fresh process -> (wall s, CPU s of the process (user + sys), assets and
    checks it ran, exit code)."""
    t = time.perf_counter()
    with tempfile.TemporaryFile("w+") as out, tempfile.TemporaryFile("w+") as err:
        proc = subprocess.Popen([sys.executable, "-m", "semplan_dag.cli", "plan", str(site), "--artifacts",
                                 str(work / "artifacts"), "--out", str(work / "out" / site.name)], cwd=work,
                                env=env, stdout=out, stderr=err, text=True)
        _, status, usage = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - t
        code = os.waitstatus_to_exitcode(status)
        out.seek(0), err.seek(0)
        stdout, stderr = out.read(), err.read()
    ran = [m.group(1) for line in stdout.splitlines() if (m := STEP.match(line))]
    if code:
        print(stdout[-2000:], stderr[-2000:], sep="\n", file=sys.stderr)
    return wall, usage.ru_utime + usage.ru_stime, ran, code


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--site", default=str(REPO / "data" / "sites" / "demo"))
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--kinds", nargs="*", default=[*PARAM_CHANGES, "mesh"],
                        choices=[*PARAM_CHANGES, "mesh"])
    parser.add_argument("--cold-runs", type=int, default=1,
                        help="cold plans of a fresh partition with the model already trained")
    parser.add_argument("--code", default=str(REPO), help="checkout whose code runs (default: this one)")
    parser.add_argument("--store", help="start from a copy of this work folder (made with --keep)")
    parser.add_argument("--keep", help="copy the work folder here after the first plan")
    parser.add_argument("--no-worker", action="store_true", help="plan every time in its own process")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench_replan_") as tmp:
        work = Path(tmp) / "work"
        env = {**os.environ, "DAGSTER_HOME": str(work / "dagster"),
               "PYTHONPATH": os.pathsep.join([str(Path(args.code).resolve()),
                                              os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep),
               "SEMPLAN_WORKER": "0" if args.no_worker else "1"}
        print(f"code: {Path(args.code).resolve()}", flush=True)
        if args.store:
            shutil.copytree(args.store, work)
            site = next(p for p in (work / "sites").iterdir() if p.is_dir())
            first = "first plan from the store"
        else:
            site = work / "sites" / Path(args.site).name
            shutil.copytree(args.site, site)
            first = "cold plan (semantic model trained in it)"
        wall, cpu, ran, code = plan(work, site, env)
        print(f"{first}: {wall:.1f} s wall, {cpu:.1f} s CPU, {len(ran)} steps, exit {code}", flush=True)
        if code:
            return 1
        if args.keep:
            shutil.rmtree(args.keep, ignore_errors=True)
            shutil.copytree(work, args.keep)
        try:
            return measure(args, work, site, env)
        finally:
            if not args.no_worker:
                print(worker(work, env, "stop"))


def worker(work: Path, env: dict, action: str) -> str:
    """`semplan worker <action>` with the plans' interpreter, folder and environment -> what it printed."""
    return subprocess.run([sys.executable, "-m", "semplan_dag.cli", "worker", action], cwd=work, env=env,
                          capture_output=True, text=True).stdout.strip()


def measure(args, work: Path, site: Path, env: dict) -> int:
    """The timed plans after the first: cold plans of fresh partitions, then each kind of change."""
    if not args.no_worker:
        t = time.perf_counter()
        while "listening" not in (said := worker(work, env, "status")) and time.perf_counter() - t < 120:
            time.sleep(0.5)
        print(f"{said} (waited {time.perf_counter() - t:.1f} s for it)", flush=True)
    colds = []
    for run in range(args.cold_runs):
        fresh = site.parent / f"{site.name}_cold{run + 1}"
        shutil.copytree(site, fresh)
        wall, cpu, ran, code = plan(work, fresh, env)
        if code:
            print(f"cold plan {run + 1}: failed (exit {code})", file=sys.stderr)
            return 1
        colds.append((wall, cpu))
        print(f"  cold plan, model trained, run {run + 1}: {wall:.1f} s wall, {cpu:.1f} s CPU, "
              f"{len(ran)} steps, load {os.getloadavg()[0]:.1f}", flush=True)
        shutil.rmtree(fresh)
    rows = []
    nochange: list[tuple[float, float]] = []
    for kind in args.kinds:
        times, assets = [], set()
        for run in range(args.runs):
            if kind == "mesh":
                move_vertex(site / "mesh.ply", run)
            else:
                section, key, values = PARAM_CHANGES[kind]
                set_key(site / "site.toml", section, key, values[run % len(values)])
            wall, cpu, ran, code = plan(work, site, env)
            if code:
                print(f"{kind}: plan failed (exit {code})", file=sys.stderr)
                return 1
            times.append((wall, cpu))
            assets |= set(ran)
            print(f"  {kind} run {run + 1}: {wall:.1f} s wall, {cpu:.1f} s CPU, {len(ran)} steps, "
                  f"load {os.getloadavg()[0]:.1f}", flush=True)
            wall0, cpu0, ran0, code0 = plan(work, site, env)
            nochange.append((wall0, cpu0))
            if ran0:
                print(f"  note: the no-change plan after {kind} ran {ran0}")
        rows.append((kind, times, sorted(assets)))
    cpu = "CPU median s" if args.no_worker else "command CPU s"
    print(f"\n{'change':<14}{'wall median s':>14}{'min':>7}{'max':>7}{cpu:>14}  assets run")
    table = rows + [("no change", nochange, ["(after each changed plan)"])] if nochange else rows
    if colds:
        table.append(("cold, trained", colds, ["(a fresh partition of the same store)"]))
    for kind, times, assets in table:
        walls, cpus = [t[0] for t in times], [t[1] for t in times]
        print(f"{kind:<14}{statistics.median(walls):14.1f}{min(walls):7.1f}{max(walls):7.1f}"
              f"{statistics.median(cpus):14.1f}  {', '.join(assets)}")
    print(f"load average during the run: {os.getloadavg()[0]:.1f} (1 min) on {os.cpu_count()} cores")
    return 0


if __name__ == "__main__":
    sys.exit(main())
