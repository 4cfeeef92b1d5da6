"""Wall time of planning 3 small sites serially vs with 2 concurrent `semplan plan` processes (issue 10).

Each mode starts from an empty artifact store and instance; the semantic model is trained once beforehand
(small settings) and copied in, so both modes time only the per-site assets. Concurrent mode: two CLI
processes at a time share one DAGSTER_HOME (SQLite instance) and one artifact store; the third site starts
when a slot frees. Prints wall time per mode, per-site times, and the CPU time of the children.

    .venv/bin/python bench/bench_concurrency.py [--size 80] [--sites 3] [--workers 2]
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
SEMPLAN = REPO / ".venv" / "bin" / "semplan"


def prepare(root: Path, n_sites: int, size_m: float) -> tuple[Path, Path]:
    """Synthetic sites and a trained model (artifact + instance) to copy into each mode's store."""
    import dagster as dg

    from semplan_dag.definitions import build_definitions
    from semplan_dag.defs.semantics import ModelConfig
    from semplan_dag.deploy import write_instance_config
    from semplan_dag.planner import plan_site
    from semplan_dag.sites import discover_sites
    from semplan_ops.core.params import SynthParams
    from semplan_ops.synthetic.generator import synth_site_dir

    sites = root / "sites"
    for i in range(n_sites):
        folder = synth_site_dir(300 + i, sites / f"s{i}", SynthParams(size_m=size_m, n_buildings=2, include_tower=False))
        with open(folder / "site.toml", "a") as fh:  # small sites: time the runs, not the coverage check
            fh.write("\n[report]\nbuilding_coverage_min = 0.0\n")
    seed = root / "seed"
    (seed / "home").mkdir(parents=True)
    write_instance_config(seed / "home" / "dagster.yaml")
    defs = build_definitions(str(sites), str(seed / "artifacts"),
                             model=ModelConfig(n_estimators=40, training_seeds=[9101], tile_size_m=80.0))
    with dg.DagsterInstance.from_config(str(seed / "home")) as instance:
        run = plan_site(defs, instance, discover_sites(sites)["s0"], until=["semantic_model"])
        assert run.success, run.error
    return sites, seed


def run_mode(root: Path, sites: Path, seed: Path, names: list[str], workers: int) -> tuple[float, dict[str, float]]:
    """Plan `names` with at most `workers` CLI processes at once; returns wall time and per-site times."""
    mode = root / f"mode{workers}"
    shutil.copytree(seed, mode)
    # each plan in one process of its own (no warm worker, no side lane): --workers is the number of
    # planning processes, and their CPU and memory are the plans' own
    env = {**os.environ, "DAGSTER_HOME": str(mode / "home"), "SEMPLAN_STATE_DIR": str(mode / "state"),
           "SEMPLAN_WORKER": "0", "SEMPLAN_LANES": "0",
           "SEMPLAN_SITES_DIR": str(sites), "SEMPLAN_ARTIFACTS": str(mode / "artifacts")}
    queue = list(names)
    running: dict[str, tuple[subprocess.Popen, float]] = {}
    times: dict[str, float] = {}
    t0 = time.perf_counter()
    while queue or running:
        while queue and len(running) < workers:
            name = queue.pop(0)
            log = open(mode / f"{name}.log", "wb")
            cmd = [str(SEMPLAN), "plan", name, "--sites-dir", str(sites), "--artifacts", str(mode / "artifacts"),
                   "--out", str(mode / "out" / name)]
            running[name] = (subprocess.Popen(cmd, cwd=mode, env=env, stdout=log, stderr=subprocess.STDOUT),
                             time.perf_counter())
        for name, (proc, start) in list(running.items()):
            if proc.poll() is not None:
                if proc.returncode != 0:
                    raise RuntimeError(f"{name} failed in mode {workers}: {(mode / f'{name}.log').read_text()[-2000:]}")
                times[name] = time.perf_counter() - start
                del running[name]
        time.sleep(0.2)
    return time.perf_counter() - t0, times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--size", type=float, default=80.0, help="site edge, m")
    parser.add_argument("--sites", type=int, default=3)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="semplan_bench_conc_") as tmp:
        root = Path(tmp)
        sites, seed = prepare(root, args.sites, args.size)
        names = [f"s{i}" for i in range(args.sites)]
        print(f"{args.sites} sites of {args.size:.0f} m, {os.cpu_count()} CPUs, load average "
              f"{os.getloadavg()[0]:.1f} at start")
        results = {}
        for workers in (1, args.workers):
            before = resource.getrusage(resource.RUSAGE_CHILDREN)
            wall, times = run_mode(root, sites, seed, names, workers)
            after = resource.getrusage(resource.RUSAGE_CHILDREN)
            cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
            results[workers] = wall
            label = "serial" if workers == 1 else f"{workers} concurrent"
            per_site = ", ".join(f"{n} {t:.1f} s" for n, t in times.items())
            print(f"{label:<13} wall {wall:7.1f} s   children CPU {cpu:7.1f} s   max RSS {after.ru_maxrss / 1024:.0f} MB"
                  f"   per site: {per_site}")
        print(f"speed-up with {args.workers} concurrent runs: {results[1] / results[args.workers]:.2f}x "
              f"(load average now {os.getloadavg()[0]:.1f})")


if __name__ == "__main__":
    main()
