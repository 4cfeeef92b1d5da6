"""Plan sites on the cluster: each site's stale or missing assets run as Dagster runs whose steps execute on
the dagster-celery workers, with the instance from DAGSTER_HOME (PostgreSQL, deploy/dagster.yaml).

    python deploy/plan_cluster.py [SITE ...] [--sites-dir DIR]

With no SITE, plans every site under the sites folder. The unpartitioned semantic model is brought up to
date first (once), then the sites are planned concurrently, one orchestrating process per site. Each run is
`dagster.execute_job` of the cluster code location's implicit asset job, reconstructable from this folder's
`cluster_defs.py` (attribute `defs`) so that workers can load it. Prints one line per site and the runs' step hosts.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
QUIET = {"loggers": {"console": {"config": {"log_level": "WARNING"}}}}


def _job():
    """The cluster location's implicit asset job, as a pointer (file + attribute) the workers can load."""
    from dagster._core.definitions.reconstruct import ReconstructableRepository

    repo = ReconstructableRepository.for_file(str(HERE / "cluster_defs.py"), "defs", working_directory=str(HERE.parent))
    return repo.get_reconstructable_job("__ASSET_JOB")


def _load_defs():
    sys.path.insert(0, str(HERE))
    import cluster_defs

    return cluster_defs.defs


def run_assets(instance, keys, partition: str | None) -> tuple[bool, str]:
    """One celery-executed run materialising `keys` (one partition or unpartitioned); (success, run id)."""
    import dagster as dg

    tags = {"semplan/cluster": "1", **({"dagster/partition": partition} if partition else {})}
    with dg.execute_job(_job(), instance=instance, asset_selection=list(keys), tags=tags, run_config=QUIET,
                        raise_on_error=False) as result:
        return result.success, result.run_id


def step_workers(instance, run_id: str) -> dict[str, str]:
    """Step key -> the celery worker that executed it, from the run's engine events."""
    from dagster import DagsterEventType

    out = {}
    for record in instance.all_logs(run_id, of_type=DagsterEventType.ENGINE_EVENT):
        event = record.dagster_event
        worker = event.engine_event_data.metadata.get("Celery worker") if event.engine_event_data else None
        if worker is not None and event.step_key:
            out[event.step_key] = str(worker.value)
    return out


def plan_one(site_name: str, sites_dir: str) -> int:
    """Register, observe and materialise what is stale or missing for one site, wave by wave (the same
    resolution as semplan_dag.planner.plan_site), each wave one celery run."""
    import dagster as dg

    from semplan_dag.planner import next_wave, observe_site, register_site, stale_or_missing
    from semplan_dag.sites import discover_sites

    defs = _load_defs()
    site = discover_sites(sites_dir)[site_name]
    graph = defs.resolve_asset_graph()
    t0 = time.perf_counter()
    planned: list[str] = []
    with dg.DagsterInstance.get() as instance:
        register_site(instance, site.name)
        observe_site(instance, site)
        while True:
            pending = {k: v for k, v in stale_or_missing(graph, instance, site.name).items()
                       if k.to_user_string() not in planned and graph.get(k).is_partitioned}
            wave = next_wave(graph, pending)
            if not wave:
                break
            planned += [k.to_user_string() for k in wave]
            ok, run_id = run_assets(instance, wave, site.name)
            if not ok:
                print(f"site {site.name}: run {run_id} FAILED", flush=True)
                return 1
            workers = step_workers(instance, run_id)
            per_worker = {w: sum(v == w for v in workers.values()) for w in sorted(set(workers.values()))}
            print(f"site {site.name}: run {run_id} ok, {len(wave)} assets, steps per celery worker: {per_worker}",
                  flush=True)
    print(f"site {site.name}: planned {len(planned)} assets in {time.perf_counter() - t0:.1f} s", flush=True)
    return 0


def plan_unpartitioned(site_names: list[str]) -> int:
    """Register the sites, then materialise the stale or missing unpartitioned assets (the semantic model)
    in one run, before the per-site runs need them."""
    import dagster as dg

    from semplan_dag.planner import register_site, stale_or_missing

    defs = _load_defs()
    graph = defs.resolve_asset_graph()
    with dg.DagsterInstance.get() as instance:
        for name in site_names:
            register_site(instance, name)
        keys = [k for k in stale_or_missing(graph, instance, site_names[0]) if not graph.get(k).is_partitioned]
        if not keys:
            return 0
        t0 = time.perf_counter()
        ok, run_id = run_assets(instance, keys, None)
        print(f"unpartitioned {', '.join(k.to_user_string() for k in keys)}: run {run_id} "
              f"{'ok' if ok else 'FAILED'} in {time.perf_counter() - t0:.1f} s", flush=True)
        return 0 if ok else 1


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("sites", nargs="*", help="site names (default: every site under --sites-dir)")
    parser.add_argument("--sites-dir", default=os.environ.get("SEMPLAN_SITES_DIR", "data/sites"))
    parser.add_argument("--one", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    os.environ["SEMPLAN_SITES_DIR"] = str(Path(args.sites_dir).resolve())
    if args.one:
        return plan_one(args.sites[0], args.sites_dir)

    from semplan_dag.sites import discover_sites

    names = args.sites or sorted(discover_sites(args.sites_dir))
    if not names:
        print(f"no sites under {args.sites_dir}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    if plan_unpartitioned(names):
        return 1
    procs = [subprocess.Popen([sys.executable, __file__, "--one", name, "--sites-dir", args.sites_dir])
             for name in names]
    codes = [p.wait() for p in procs]
    print(f"planned {len(names)} sites on the cluster in {time.perf_counter() - t0:.1f} s: "
          f"{sum(c == 0 for c in codes)} ok, {sum(c != 0 for c in codes)} failed", flush=True)
    return 0 if not any(codes) else 1


if __name__ == "__main__":
    sys.exit(main())
