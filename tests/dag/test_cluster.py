"""Distributed execution (issue 10): two small sites planned through dagster-celery workers with a Redis broker,
the instance on PostgreSQL (deploy/dagster.yaml) and artifacts on the shared artifact store.

Starts the throwaway cluster of `deploy/cluster.sh` (PostgreSQL + Redis + two workers on loopback), runs
`deploy/plan_cluster.py`, and checks: both sites planned, every artifact readable, every step executed on a
celery worker (both workers used), and the runs recorded in PostgreSQL. Skipped with the reason when
redis-server, PostgreSQL or dagster-celery are not installed. Run with `pytest -m cluster`.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from upath import UPath

from semplan_dag.io_manager import load_artifact

pytestmark = pytest.mark.cluster

REPO = Path(__file__).resolve().parents[2]
CLUSTER = REPO / "deploy" / "cluster.sh"
SITES = ("east", "west")
#: A small semantic model keeps the test to a few minutes (cluster_defs.py reads these).
MODEL_ENV = {"SEMPLAN_MODEL_ESTIMATORS": "40", "SEMPLAN_MODEL_SEEDS": "9101", "SEMPLAN_MODEL_TILE_M": "80"}


def _missing_services() -> str:
    check = subprocess.run(["bash", str(CLUSTER), "check"], capture_output=True, text=True)
    return "" if check.returncode == 0 else check.stdout.strip() or check.stderr.strip()


@pytest.fixture()
def cluster(tmp_path, small_site_params, make_site):
    reason = _missing_services()
    if reason:
        pytest.skip(f"cluster services unavailable: {reason}")
    code = tmp_path / "code"  # workers and planner import this copy: concurrent edits cannot change code versions
    for package in ("semplan_ops", "semplan_dag"):
        shutil.copytree(REPO / package, code / package, ignore=shutil.ignore_patterns("__pycache__"))
    sites = tmp_path / "sites"
    for i, name in enumerate(SITES):
        make_site(sites, name, 61 + i, small_site_params)
    env = {**os.environ, **MODEL_ENV, "PYTHONPATH": str(code), "SEMPLAN_SITES_DIR": str(sites), "SEMPLAN_ARTIFACTS": str(tmp_path / "artifacts"),
           "SEMPLAN_STATE_DIR": str(tmp_path / "state")}
    start = subprocess.run(["bash", str(CLUSTER), "start"], env=env, capture_output=True, text=True, timeout=300)
    assert start.returncode == 0, start.stderr[-3000:]
    folder = start.stdout.strip().splitlines()[-1]
    try:
        for line in Path(folder, "cluster.env").read_text().splitlines():
            key, value = line.removeprefix("export ").split("=", 1)
            env[key] = value.strip('"')
        yield env
    finally:
        subprocess.run(["bash", str(CLUSTER), "stop", folder], env=env, timeout=120)
    assert not Path(folder).exists()


def test_two_sites_on_celery_workers(cluster):
    env = cluster
    plan = subprocess.run([sys.executable, str(REPO / "deploy" / "plan_cluster.py"), *SITES], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=900)
    assert plan.returncode == 0, plan.stdout[-3000:] + plan.stderr[-3000:]
    assert "planned 2 sites on the cluster" in plan.stdout and "2 ok, 0 failed" in plan.stdout

    # the instance is PostgreSQL, and it holds the runs: every step of every run ran on a celery worker
    code = r"""
import json, sys
import dagster as dg
sys.path.insert(0, "deploy")
from plan_cluster import step_workers
with dg.DagsterInstance.get() as instance:
    runs = instance.get_runs(filters=dg.RunsFilter(tags={"semplan/cluster": "1"}))
    out = {"storage": type(instance.run_storage).__name__, "runs": []}
    for run in runs:
        steps = {r.dagster_event.step_key for r in instance.all_logs(run.run_id, of_type=dg.DagsterEventType.STEP_SUCCESS)}
        out["runs"].append({"status": run.status.value, "partition": run.tags.get("dagster/partition"),
                            "steps": sorted(steps), "workers": step_workers(instance, run.run_id)})
print(json.dumps(out))
"""
    probe = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=env, capture_output=True, text=True, timeout=120)
    assert probe.returncode == 0, probe.stderr[-3000:]
    info = json.loads(probe.stdout.strip().splitlines()[-1])
    assert info["storage"] == "PostgresRunStorage"
    runs = info["runs"]
    assert runs and all(r["status"] == "SUCCESS" for r in runs)
    assert {r["partition"] for r in runs} == {None, *SITES}
    used = set()
    for run in runs:
        assert run["steps"] and set(run["steps"]) <= set(run["workers"]), run
        used |= set(run["workers"].values())
    assert used == {"semplan-w1@" + os.uname().nodename, "semplan-w2@" + os.uname().nodename}, used

    # the artifacts of both sites are on the shared store, complete and readable
    artifacts = Path(env["SEMPLAN_ARTIFACTS"])
    kinds = {".parquet": "table", ".zarr": "bundle", ".files": "files", ".json": "json", ".skops": "model"}
    for site in SITES:
        stored = sorted(p for p in artifacts.glob(f"*/{site}.*"))
        assets = {p.parent.name for p in stored}
        assert {"proxy_mesh", "viewpoints", "sky_view_ratios"} <= assets
        for path in stored:
            assert load_artifact(UPath(path), kinds[path.suffix]) is not None
    assert not list(artifacts.rglob("*.tmp")), "a temporary artifact was left behind"
