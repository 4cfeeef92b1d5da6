"""Planning time and peak memory against face count (issue 18): synthetic sites of growing size
(`semplan synth` at 1 m edges, buildings and trees in proportion to the area) are each planned end to end
by `semplan plan` in a fresh process, with the semantic model already trained for the store (a small
warm-up site trains it first). Prints faces, wall time, CPU time and the peak resident memory of the
plan process (getrusage of the child), so the growth with face count is visible.

With --profile, each plan process also samples its resident memory (psutil, every 20 ms) and prints,
per Dagster step (from the run's step events), its wall and CPU time, the RSS when the step started, its
peak during the step and the growth over the step; the stages that set the peak come first. The time
outside steps (imports, input checks, Dagster's own work, export) is the row "(outside steps)".

With --warm, plans run as `semplan plan` runs them by default: in the warm planning worker the first
(training) plan starts, with the report's references in a side lane (`semplan_dag.worker`,
`planner.lanes`). Wall time is then what a user waits; CPU and peak memory are not the plan's (its work is
in the worker's children), so they are not printed.

    python bench/bench_scale.py [--sizes 120 200 350 650] [--keep DIR [--tag T]] [--profile] [--warm]

Size 650 m gives ~1M faces (about 2.4 faces per m^2 at 1 m edges).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import threading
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


def profiled_plan(profile: Path, argv: list[str]) -> int:
    """Run `semplan <argv>` in this process while sampling its RSS; write the per-step profile (JSON list
    of {step, seconds, cpu_s, start_mb, peak_mb, end_mb}) to `profile`. Returns the CLI's exit code."""
    import psutil

    samples: list[tuple[float, float, float]] = []
    done = threading.Event()
    me = psutil.Process()

    def sample() -> None:
        while not done.is_set():
            cpu = me.cpu_times()
            samples.append((time.time(), me.memory_info().rss / 2 ** 20, cpu.user + cpu.system))
            done.wait(0.02)

    t0 = time.time()
    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    from semplan_dag.cli import main as cli_main

    code = cli_main(argv)
    done.set()
    sampler.join()
    import dagster as dg
    from semplan_dag.planner import StepClock

    instance = dg.DagsterInstance.get()
    steps, inside = [], []
    for record in instance.get_run_records(dg.RunsFilter(tags={"semplan/pid": str(os.getpid())})):
        if record.create_timestamp.timestamp() < t0:
            continue
        clock = StepClock()
        for entry in instance.all_logs(record.dagster_run.run_id):
            step = clock.feed(entry)
            if step is None:
                continue
            key, a, b, _ = step
            window = [m for t, m, _ in samples if a <= t <= b] or [0.0]
            before = [(m, c) for t, m, c in samples if t <= a] or [(0.0, 0.0)]
            after = [(m, c) for t, m, c in samples if t >= b] or [(0.0, 0.0)]
            steps.append({"step": key, "seconds": b - a, "cpu_s": after[0][1] - before[-1][1],
                          "start_mb": before[-1][0], "peak_mb": max(window), "end_mb": after[0][0]})
            inside.append((a, b))
    outside = [m for t, m, _ in samples if not any(a <= t <= b for a, b in inside)] or [0.0]
    steps.append({"step": "(outside steps)", "seconds": samples[-1][0] - samples[0][0] - sum(s["seconds"] for s in steps),
                  "cpu_s": samples[-1][2] - samples[0][2] - sum(s["cpu_s"] for s in steps),
                  "start_mb": outside[0], "peak_mb": max(outside), "end_mb": outside[-1]})
    profile.write_text(json.dumps(steps))
    return code


def print_profile(profile: Path, top: int = 12) -> None:
    """The steps of a profile by peak RSS, highest first."""
    steps = sorted(json.loads(profile.read_text()), key=lambda s: -s["peak_mb"])
    print(f"    {'step':<34}{'wall s':>7}{'cpu s':>7}{'start MB':>10}{'peak MB':>9}{'growth':>8}{'end MB':>8}")
    for s in steps[:top]:
        print(f"    {s['step']:<34}{s['seconds']:7.1f}{s['cpu_s']:7.1f}{s['start_mb']:10.0f}{s['peak_mb']:9.0f}"
              f"{s['peak_mb'] - s['start_mb']:8.0f}{s['end_mb']:8.0f}")


def faces_of(mesh: Path) -> int:
    with open(mesh, "rb") as fh:
        header = fh.read(4096).split(b"end_header")[0].decode(errors="replace")
    return int(FACES.search(header).group(1))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", type=float, nargs="+", default=[120.0, 200.0, 350.0, 650.0],
                        help="site edge lengths, m (650 m ~ 1M faces)")
    parser.add_argument("--keep", help="keep the work folder here (default: a temporary folder, removed); an "
                                       "existing one keeps its trained model")
    parser.add_argument("--tag", default="", help="suffix of the site names, so a kept work folder plans them anew")
    parser.add_argument("--profile", action="store_true",
                        help="sample each plan's RSS and print the per-step memory profile")
    parser.add_argument("--warm", action="store_true", help="plan in the warm worker, with the side lane")
    parser.add_argument("--profile-child", help=argparse.SUPPRESS)
    args, rest = parser.parse_known_args()
    if args.profile_child:
        return profiled_plan(Path(args.profile_child), rest)
    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="bench_scale_"))
    work.mkdir(parents=True, exist_ok=True)
    # each plan in one process of its own (no warm worker, no side lane): its peak resident memory is the
    # whole plan's
    env = {**os.environ, "DAGSTER_HOME": str(work / "dagster"), "SEMPLAN_WORKER": "0", "SEMPLAN_LANES": "0",
           "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep)}
    if args.warm:
        env.update(SEMPLAN_WORKER="1", SEMPLAN_LANES="1")
    semplan = [sys.executable, "-m", "semplan_dag.cli"]
    try:
        sizes = [80.0, *args.sizes]  # the first, small site trains the semantic model
        print(f"{'size m':>7}{'faces':>10}{'wall s':>9}{'cpu s':>8}{'peak MB':>9}  result")
        for i, size in enumerate(sizes):
            site = work / "sites" / (f"scale{int(size)}" + (args.tag if i else ""))
            scale = (size / 200.0) ** 2  # the demo's density: 6 buildings and 40 trees on 200 m x 200 m
            synth_site_dir(100 + i, site, SynthParams(size_m=size, n_buildings=max(2, min(200, round(6 * scale))),
                                                     n_trees=max(5, min(5000, round(40 * scale))),
                                                     include_tower=size >= 200.0), name=site.name)
            profile = work / f"profile_{site.name}.json"
            cli = [sys.executable, str(Path(__file__).resolve()), "--profile-child", str(profile)] \
                if args.profile else semplan
            code, wall, cpu, peak, text = run([*cli, "plan", str(site), "--artifacts", str(work / "artifacts"),
                                               "--out", str(work / "out" / site.name)], work, env)
            last = [line for line in text.splitlines() if line.startswith("  images") or "error" in line]
            label = "model training + plan" if i == 0 else (last[0].strip() if last else f"exit {code}")
            usage = f"{'-':>8}{'-':>9}" if args.warm else f"{cpu:8.1f}{peak:9.0f}"
            print(f"{size:7.0f}{faces_of(site / 'mesh.ply'):10d}{wall:9.1f}{usage}  {label}", flush=True)
            if args.warm and i == 0:
                # the timed plans start once the worker the training plan started is listening
                deadline = time.monotonic() + 120
                while time.monotonic() < deadline and "listening" not in subprocess.run(
                        [*semplan, "worker", "status"], cwd=work, env=env, capture_output=True, text=True).stdout:
                    time.sleep(0.5)
            if code:
                print(text[-3000:])
            elif args.profile and i > 0:
                print_profile(profile)
    finally:
        if args.warm:
            subprocess.run([*semplan, "worker", "stop"], cwd=work, env=env, capture_output=True)
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
