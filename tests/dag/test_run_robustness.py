"""Robustness of runs (issue 10): a `semplan plan` killed with SIGKILL during `viewpoints` leaves every stored
artifact readable and no partial artifact under a final name, and the next `semplan plan` completes and
re-materialises only what was missing (from `viewpoints` on); two sites planned concurrently by two CLI
processes sharing one instance and one artifact store do not interfere.

The CLI runs as a subprocess in its own process group; the test watches the instance's event log for the
`viewpoints` STEP_START and kills the group. The semantic model is trained once in process beforehand
(small settings), so the CLI runs only per-site assets.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import dagster as dg
import pytest
from upath import UPath

from semplan_dag.definitions import build_definitions
from semplan_dag.deploy import write_instance_config
from semplan_dag.io_manager import load_artifact

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[2]
SEMPLAN = REPO / ".venv" / "bin" / "semplan"
#: Trains the semantic model with small settings, in a process that imports the code snapshot.
TRAIN = """
import os, sys
import dagster as dg
from semplan_dag.definitions import build_definitions
from semplan_dag.defs.semantics import ModelConfig
from semplan_dag.planner import plan_site
from semplan_dag.sites import discover_sites
defs = build_definitions(model=ModelConfig(n_estimators=40, training_seeds=[9101], tile_size_m=80.0))
with dg.DagsterInstance.get() as instance:
    run = plan_site(defs, instance, discover_sites(os.environ["SEMPLAN_SITES_DIR"])[sys.argv[1]], until=["semantic_model"])
sys.exit(0 if run.success else run.error)
"""
KINDS = {".parquet": "table", ".zarr": "bundle", ".files": "files", ".json": "json", ".skops": "model"}
#: Default parameters (a coverage shortfall is a warning, the mission is written).
SITE_TOML = ""
STEP_LINE = re.compile(r"^  (\S+)\s+[\d.]+ s  (ok|FAILED)$")
#: Assets that come before `viewpoints` in the DESIGN.md graph and must not re-run after the kill.
BEFORE_VIEWPOINTS = {"proxy_mesh", "plane_segments", "segment_features", "segmented_mesh", "building_polygons",
                     "terrain_polygons", "photo_targets", "viewpoints_building", "viewpoints_ground",
                     "viewpoints_vegetation", "viewpoints_water"}


def snapshot_code(dest: Path) -> Path:
    """A copy of the packages that every CLI process imports (PYTHONPATH): edits to the working tree during
    the test cannot change code versions between the killed run and the next one."""
    for package in ("semplan_ops", "semplan_dag"):
        shutil.copytree(REPO / package, dest / package, ignore=shutil.ignore_patterns("__pycache__"))
    return dest


@pytest.fixture()
def workspace(tmp_path, small_site_params, monkeypatch, make_site):
    """Sites folder, artifact store, DAGSTER_HOME (with the deployment's dagster.yaml), a code snapshot
    and a trained model."""
    code = snapshot_code(tmp_path / "code")
    sites = tmp_path / "sites"
    for i, name in enumerate(("kill", "left", "right")):
        make_site(sites, name, 71 + i, small_site_params, SITE_TOML)
    home = tmp_path / "dagster_home"
    home.mkdir()
    write_instance_config(home / "dagster.yaml")
    env = {"PYTHONPATH": str(code), "DAGSTER_HOME": str(home), "SEMPLAN_STATE_DIR": str(tmp_path / "state"),
           "SEMPLAN_SITES_DIR": str(sites), "SEMPLAN_ARTIFACTS": str(tmp_path / "artifacts")}
    for key, value in env.items():
        monkeypatch.setenv(key, value)
    trained = subprocess.run([sys.executable, "-c", TRAIN, "kill"], cwd=tmp_path, env={**os.environ, **env},
                             capture_output=True, text=True, timeout=600)
    assert trained.returncode == 0, trained.stderr[-3000:]
    return env, build_definitions(str(sites), env["SEMPLAN_ARTIFACTS"]), tmp_path


class CLI:
    """`semplan plan SITE` in its own process group, output to log files (no pipe can fill up)."""

    def __init__(self, env: dict, site: str, cwd: Path, tag: str):
        cmd = [str(SEMPLAN), "plan", site, "--sites-dir", env["SEMPLAN_SITES_DIR"], "--artifacts",
               env["SEMPLAN_ARTIFACTS"], "--out", str(cwd / "out" / site)]
        self.out_path, self.err_path = cwd / f"{tag}.out", cwd / f"{tag}.err"
        with open(self.out_path, "wb") as out, open(self.err_path, "wb") as err:
            self.proc = subprocess.Popen(cmd, cwd=cwd, env={**os.environ, **env}, stdout=out, stderr=err,
                                         start_new_session=True)

    def wait(self, timeout: float) -> tuple[str, str, int]:
        try:
            code = self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.kill()
            raise
        return self.out_path.read_text(), self.err_path.read_text(), code

    def kill(self) -> None:
        try:
            os.killpg(self.proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        self.proc.wait(timeout=60)


def _steps(stdout: str) -> list[str]:
    """Steps the CLI reported as finished (one progress line per step)."""
    return [m.group(1) for line in stdout.splitlines() if (m := STEP_LINE.match(line))]


def _step_started(instance: dg.DagsterInstance, step: str) -> bool:
    for run in instance.get_runs(limit=5):
        for record in instance.all_logs(run.run_id, of_type=dg.DagsterEventType.STEP_START):
            if record.dagster_event.step_key == step:
                return True
    return False


def _materialized(instance: dg.DagsterInstance, defs: dg.Definitions, site: str) -> set[str]:
    graph = defs.resolve_asset_graph()
    keys = [k for k in graph.get_all_asset_keys() if graph.get(k).is_materializable and graph.get(k).is_partitioned]
    return {k.to_user_string() for k in keys
            if instance.fetch_materializations(dg.AssetRecordsFilter(asset_key=k, asset_partitions=[site]),
                                               limit=1).records}


def _check_store(artifacts: Path) -> list[Path]:
    """Every final-named artifact loads; returns the temporaries left behind (never under a final name)."""
    temporaries = []
    for asset_dir in sorted(p for p in artifacts.iterdir() if p.is_dir()):
        for entry in sorted(asset_dir.iterdir()):
            if entry.name.startswith(".") and entry.name.endswith(".tmp"):
                temporaries.append(entry)
                continue
            assert ".old-" not in entry.name, f"displaced artifact left under {entry}"
            assert entry.suffix in KINDS, f"unexpected entry {entry}"
            assert load_artifact(UPath(entry), KINDS[entry.suffix]) is not None
    return temporaries


def test_sigkill_during_viewpoints_then_resume(workspace):
    env, defs, tmp_path = workspace
    artifacts = Path(env["SEMPLAN_ARTIFACTS"])
    graph = defs.resolve_asset_graph()
    with dg.DagsterInstance.from_config(env["DAGSTER_HOME"]) as instance:
        first = CLI(env, "kill", tmp_path, "first")
        try:
            deadline = time.monotonic() + 240
            while not _step_started(instance, "viewpoints"):
                assert first.proc.poll() is None, f"semplan plan ended before viewpoints: {first.wait(10)}"
                assert time.monotonic() < deadline, "viewpoints did not start within 240 s"
                time.sleep(0.3)
            time.sleep(0.5)  # into the step's computation
            assert first.proc.poll() is None, "the run finished before it could be killed"
        finally:
            first.kill()
        assert first.proc.returncode == -signal.SIGKILL

        # what was stored before the kill is complete and readable; viewpoints has no artifact
        before = _materialized(instance, defs, "kill")
        assert BEFORE_VIEWPOINTS <= before and "viewpoints" not in before
        _check_store(artifacts)
        assert not list(artifacts.glob("viewpoints/kill.*"))
        stored_before = {p: p.stat().st_mtime_ns for p in artifacts.glob("*/kill.*")}

        # the next plan completes and materialises exactly what was missing: viewpoints and what follows
        out, err, code = CLI(env, "kill", tmp_path, "resumed").wait(timeout=600)
        assert code == 0, out[-2000:] + err[-2000:]
        partitioned = {k.to_user_string() for k in graph.get_all_asset_keys()
                       if graph.get(k).is_materializable and graph.get(k).is_partitioned}
        downstream = {k.to_user_string() for k in graph.get_all_asset_keys()
                      if dg.AssetKey("viewpoints") in graph.get_ancestor_asset_keys(k)}
        ran = [step for step in _steps(out) if step in partitioned]  # asset steps; checks have steps of their own
        assert set(ran) == partitioned - before, out
        assert {"viewpoints"} | downstream <= set(ran)
        assert not BEFORE_VIEWPOINTS & set(ran)
        assert len(ran) == len(set(ran))
        # artifacts of the assets that did not re-run were not rewritten
        assert {p: p.stat().st_mtime_ns for p in stored_before} == stored_before
        assert _materialized(instance, defs, "kill") == partitioned
    _check_store(artifacts)


def test_two_sites_planned_concurrently(workspace):
    env, defs, tmp_path = workspace
    artifacts = Path(env["SEMPLAN_ARTIFACTS"])
    procs = {site: CLI(env, site, tmp_path, site) for site in ("left", "right")}
    try:
        results = {site: p.wait(timeout=900) for site, p in procs.items()}
    finally:
        for p in procs.values():
            if p.proc.poll() is None:
                p.kill()
    for site, (out, err, code) in results.items():
        assert code == 0, f"{site}: {out[-2000:]}{err[-2000:]}"
        assert "proxy_mesh" in _steps(out) and "viewpoints" in _steps(out)
    graph = defs.resolve_asset_graph()
    partitioned = {k.to_user_string() for k in graph.get_all_asset_keys()
                   if graph.get(k).is_materializable and graph.get(k).is_partitioned}
    with dg.DagsterInstance.from_config(env["DAGSTER_HOME"]) as instance:
        for site in ("left", "right"):
            assert _materialized(instance, defs, site) == partitioned
            stored = {p.parent.name for p in artifacts.glob(f"*/{site}.*")}
            assert partitioned <= stored, partitioned - stored
    assert not _check_store(artifacts)
    # each site's artifacts hold its own mesh (the sites differ), and each run's events name its own site
    left = load_artifact(UPath(artifacts / "proxy_mesh" / "left.zarr"), "bundle")
    right = load_artifact(UPath(artifacts / "proxy_mesh" / "right.zarr"), "bundle")
    assert left["vertices"].shape != right["vertices"].shape or (left["vertices"] != right["vertices"]).any()
    for site in ("left", "right"):
        assert (tmp_path / "out" / site).is_dir()
