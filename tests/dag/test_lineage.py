"""Lineage through the Dagster UI's own API (issue 10): a headless webserver on 127.0.0.1 serves the asset
graph of DESIGN.md over GraphQL; after one site's `[skyview]` section changes, exactly the asset of that
partition that reads the section (`sky_view_ratios`) reports STALE, with the section as its stale cause, and
the automation sensor, run by a real `dagster-daemon`, materialises that asset and what depends on it
(`energy_graph`, `aco_route`, `flight_mission`, ...) for that partition only, once each, then requests nothing.
Dagster marks only the direct children of a changed input STALE; their descendants stay FRESH until the
children re-run, and eager automation then re-runs them in the same run.

Bounded: the webserver and the daemon each run in their own process group (setsid) and are killed as a group
at the end, also on failure; every wait has a deadline (whole test ~2-3 min on a loaded 2-core machine).
The site sensor is stopped through GraphQL before the daemon starts: the test records the new observation
itself with `observe_site`, exactly as the site sensor does, so the daemon's only job is the automation sensor.
Every subprocess imports a snapshot of the code taken at the start, so edits to the working tree during the
test cannot change code versions (and with them staleness) halfway.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

import dagster as dg
import pytest

from semplan_dag.definitions import build_definitions
from semplan_dag.deploy import write_instance_config
from semplan_dag.planner import observe_site
from semplan_dag.sites import discover_sites

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[2]
VENV_BIN = REPO / ".venv" / "bin"
LOCATION = {"repositoryLocationName": "semplan", "repositoryName": "__repository__"}
#: Plans one site (argv: site [until ...]) with a small semantic model, in a process that imports the code snapshot.
PLAN = """
import os, sys
import dagster as dg
from semplan_dag.definitions import build_definitions
from semplan_dag.defs.semantics import ModelConfig
from semplan_dag.planner import plan_site
from semplan_dag.sites import discover_sites
defs = build_definitions(model=ModelConfig(n_estimators=40, training_seeds=[9101], tile_size_m=80.0))
with dg.DagsterInstance.get() as instance:
    run = plan_site(defs, instance, discover_sites(os.environ["SEMPLAN_SITES_DIR"])[sys.argv[1]], until=sys.argv[2:] or None)
sys.exit(0 if run.success else run.error)
"""

#: The asset table of DESIGN.md ("Asset graph"): asset -> the assets it is computed from. Parameter sources
#: are listed separately below. `semantic_model` is computed from the training tiles (`training_data`).
DESIGN_EDGES: dict[str, set[str]] = {
    "proxy_mesh": {"site_mesh"},
    "plane_segments": {"proxy_mesh"},
    "segment_features": {"proxy_mesh", "plane_segments"},
    "semantic_model": {"training_data"},
    "segmented_mesh": {"segment_features", "semantic_model"},
    "building_polygons": {"segmented_mesh", "proxy_mesh"},
    "terrain_polygons": {"segmented_mesh", "plane_segments"},
    "photo_targets": {"building_polygons", "terrain_polygons"},
    "dsm_shell": {"proxy_mesh"},
    **{f"viewpoints_{c}": {"photo_targets"} for c in ("building", "ground", "vegetation", "water")},
    "viewpoints": {f"viewpoints_{c}" for c in ("building", "ground", "vegetation", "water")},
    "safe_viewpoints": {"viewpoints", "dsm_shell"},
    "sky_view_ratios": {"safe_viewpoints", "proxy_mesh"},
    "coverage_closure": {"sky_view_ratios", "photo_targets", "proxy_mesh", "dsm_shell"},
    "energy_graph": {"coverage_closure", "dsm_shell"},
    "aco_route": {"energy_graph"},
    "flight_mission": {"aco_route"},
    "plan_report": {"aco_route", "coverage_closure"},
}
#: Deliberate deviation from DESIGN.md's table: the mission is written after the measured plan, whose
#: blocking checks (clearance, battery, building coverage) guard it while the report itself is kept.
DEVIATION_EDGES: dict[str, set[str]] = {"flight_mission": {"plan_report"},
                                        # terrain sweeps fly terrain-following on the DSM (issue 16)
                                        **{f"viewpoints_{c}": {"dsm_shell"} for c in ("ground", "vegetation", "water")}}
#: Assets beyond DESIGN.md's table, with their inputs: the comparison baselines of the plan report (§4 of the
#: paper) flown over the same shell from the same home, and the cached evaluations of each plan's views
#: (coverage depends on the poses, not on the flight order).
EXTRA_EDGES: dict[str, set[str]] = {
    **{f"baseline_{k}": {"segmented_mesh", "dsm_shell", "proxy_mesh"} for k in ("geometric", "oblique")},
    **{f"baseline_{k}_coverage": {f"baseline_{k}", "segmented_mesh", "dsm_shell", "proxy_mesh"}
       for k in ("geometric", "oblique")},
    **{f"baseline_{k}_route": {f"baseline_{k}", "segmented_mesh", "dsm_shell", "proxy_mesh"}
       for k in ("geometric", "oblique")},
    "plan_coverage": {"coverage_closure", "segmented_mesh", "dsm_shell", "proxy_mesh"},
    # the report's drawing of the mesh (decimated, class map), made once per mesh and labels
    "report_scene": {"segmented_mesh", "proxy_mesh"},
}
SOURCES = {"site_mesh", "training_data"}
#: DESIGN.md: "a changed `route` section re-materializes only energy_graph/aco_route/flight_mission/plan_report"
#: (the baselines are flown with the paper's route settings and are not re-flown).
ROUTE_SCOPE = {"energy_graph", "aco_route", "flight_mission", "plan_report"}
#: Default parameters (a coverage shortfall is a warning, the mission is written).
SITE_TOML = ""

ASSET_GRAPH_QUERY = """
query { assetNodes { assetKey { path } dependencyKeys { path } isMaterializable isObservable isPartitioned } }
"""
STALE_QUERY = """
query ($partition: String!, $keys: [AssetKeyInput!]) {
  assetNodes(assetKeys: $keys) { assetKey { path }
    staleStatus(partition: $partition)
    staleCauses(partition: $partition) { key { path } partitionKey category reason dependency { path } } }
}
"""
SENSOR_QUERY = """
query ($selector: SensorSelector!) {
  sensorOrError(sensorSelector: $selector) {
    __typename
    ... on Sensor { id sensorState { id status ticks(limit: 20) { id status timestamp runIds } } }
  }
}
"""
STOP_SENSOR = """
mutation ($id: String!) { stopSensor(id: $id) { __typename
  ... on StopSensorMutationResult { instigationState { status } } ... on PythonError { message } } }
"""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _kill_group(proc: subprocess.Popen) -> None:
    """SIGTERM the process group, then SIGKILL whatever is left after 10 s."""
    if proc.poll() is not None and proc.returncode is not None:
        try:
            os.killpg(proc.pid, 0)
        except ProcessLookupError:
            return
    for sig, wait in ((signal.SIGTERM, 10.0), (signal.SIGKILL, 5.0)):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            return
        try:
            proc.wait(timeout=wait)
        except subprocess.TimeoutExpired:
            continue
        try:
            os.killpg(proc.pid, 0)
        except ProcessLookupError:
            return


class GraphQL:
    def __init__(self, port: int):
        self.url = f"http://127.0.0.1:{port}/graphql"

    def __call__(self, query: str, **variables) -> dict:
        body = json.dumps({"query": query, "variables": variables}).encode()
        req = urllib.request.Request(self.url, data=body, headers={"Content-Type": "application/json"})
        try:
            with urllib.request.urlopen(req, timeout=60) as resp:
                payload = json.loads(resp.read())
        except urllib.error.HTTPError as exc:
            raise AssertionError(f"GraphQL answered {exc.code}: {exc.read()[:2000]!r}") from None
        assert "errors" not in payload, payload["errors"]
        return payload["data"]


def _wait(predicate, timeout: float, what: str, step: float = 1.0):
    deadline = time.monotonic() + timeout
    last = None
    while time.monotonic() < deadline:
        try:
            last = predicate()
        except (OSError, AssertionError) as exc:  # server not up yet, or answered with an error
            last = exc
        else:
            if last:
                return last
        time.sleep(step)
    raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what} (last: {last!r})")


def snapshot_code(dest: Path) -> Path:
    """A copy of the packages and workspace.yaml that every subprocess imports (PYTHONPATH): edits to the
    working tree during the test cannot change code versions between the planning and the webserver."""
    for package in ("semplan_ops", "semplan_dag"):
        shutil.copytree(REPO / package, dest / package, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(REPO / "workspace.yaml", dest / "workspace.yaml")
    return dest


@pytest.fixture()
def env(tmp_path, monkeypatch, make_site):
    """Two small sites, a DAGSTER_HOME with the deployment's dagster.yaml, a code snapshot, and the
    environment the planner, the webserver and the daemon load the code location with."""
    code = snapshot_code(tmp_path / "code")
    sites = tmp_path / "sites"
    make_site(sites, "alpha", 31, _small(), SITE_TOML)
    make_site(sites, "beta", 32, _small(), SITE_TOML)
    home = tmp_path / "dagster_home"
    home.mkdir()
    write_instance_config(home / "dagster.yaml")
    values = {"PYTHONPATH": str(code), "DAGSTER_HOME": str(home), "SEMPLAN_SITES_DIR": str(sites),
              "SEMPLAN_ARTIFACTS": str(tmp_path / "artifacts"), "SEMPLAN_STATE_DIR": str(tmp_path / "state")}
    for key, value in values.items():
        monkeypatch.setenv(key, value)
    return values


def _small():
    from semplan_ops.core.params import SynthParams

    return SynthParams(size_m=80.0, n_buildings=2, include_tower=False)


def _spawn(cmd: list[str], env: dict, log: Path) -> subprocess.Popen:
    with open(log, "wb") as fh:
        return subprocess.Popen(cmd, cwd=env["PYTHONPATH"], env={**os.environ, **env}, stdout=fh,
                                stderr=subprocess.STDOUT, start_new_session=True)


def _plan(env: dict, site: str, *until: str) -> None:
    done = subprocess.run([sys.executable, "-c", PLAN, site, *until], cwd=env["PYTHONPATH"], env={**os.environ, **env},
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]


def _graph_from_graphql(gql: GraphQL) -> dict[str, set[str]]:
    nodes = gql(ASSET_GRAPH_QUERY)["assetNodes"]
    return {"/".join(n["assetKey"]["path"]): {"/".join(d["path"]) for d in n["dependencyKeys"]} for n in nodes}


def _graph_in_process(defs: dg.Definitions) -> dict[str, set[str]]:
    graph = defs.resolve_asset_graph()
    return {k.to_user_string(): {p.to_user_string() for p in graph.get(k).parent_keys} for k in graph.get_all_asset_keys()}


def _partitioned_assets(gql: GraphQL) -> list[dict]:
    """Asset key inputs of the materializable partitioned assets (staleStatus(partition:) only applies to those)."""
    nodes = gql(ASSET_GRAPH_QUERY)["assetNodes"]
    return [{"path": n["assetKey"]["path"]} for n in nodes if n["isMaterializable"] and n["isPartitioned"]]


def _stale_nodes(gql: GraphQL, partition: str) -> list[dict]:
    return gql(STALE_QUERY, partition=partition, keys=_partitioned_assets(gql))["assetNodes"]


def _stale(gql: GraphQL, partition: str) -> dict[str, str]:
    """staleStatus of every materializable partitioned asset for one partition."""
    return {"/".join(n["assetKey"]["path"]): n["staleStatus"] for n in _stale_nodes(gql, partition)}


def _materialized_since(instance: dg.DagsterInstance, keys, after_id: int) -> list[tuple[str, str | None]]:
    """(asset, partition) of every materialization of `keys` stored after event id `after_id`."""
    out = []
    for key in keys:
        records = instance.fetch_materializations(dg.AssetRecordsFilter(asset_key=key, after_storage_id=after_id),
                                                  limit=100).records
        out += [(key.to_user_string(), r.partition_key) for r in records]
    return sorted(out)


def test_lineage_staleness_and_automation(env, tmp_path):
    defs = build_definitions(env["SEMPLAN_SITES_DIR"], env["SEMPLAN_ARTIFACTS"])
    instance = dg.DagsterInstance.from_config(env["DAGSTER_HOME"])
    sites = discover_sites(env["SEMPLAN_SITES_DIR"])
    port = _free_port()
    web = _spawn([str(VENV_BIN / "dagster-webserver"), "-w", "workspace.yaml", "-h", "127.0.0.1", "-p", str(port)],
                 env, tmp_path / "webserver.log")
    daemon = None
    try:
        # alpha is planned in full; beta only up to its proxy mesh (its other assets stay missing)
        _plan(env, "alpha")
        _plan(env, "beta", "proxy_mesh")

        gql = GraphQL(port)
        _wait(lambda: gql("query { version }")["version"], 180, "the webserver to answer")
        served = _wait(lambda: _graph_from_graphql(gql) or None, 120, "the code location to load")

        # 1. the graph the UI serves is the one the Definitions build, and it is DESIGN.md's graph
        assert served == _graph_in_process(defs)
        params = {k for k in served if k.endswith("_params")}
        present = set(served) - params - SOURCES
        edges = {**DESIGN_EDGES, **EXTRA_EDGES}
        assert present <= set(edges), f"assets not in DESIGN.md: {present - set(edges)}"
        assert SOURCES <= set(served)
        lineage = _closure(edges)
        for asset in sorted(present):
            design = edges[asset]
            assert design <= set(served), f"{asset}: DESIGN.md inputs {design - set(served)} are not in the graph"
            data_deps = served[asset] - params
            assert design <= data_deps, f"{asset}: missing DESIGN.md inputs {design - data_deps}"
            # extra inputs are fine only when DESIGN.md's graph already has them upstream (no new lineage)
            extra = data_deps - design - set(EXTRA_EDGES) - DEVIATION_EDGES.get(asset, set())
            assert extra <= lineage[asset], f"{asset}: inputs {extra} are not upstream of it in DESIGN.md"
            if asset not in SOURCES and asset != "semantic_model":
                assert served[asset] & params, f"{asset} depends on no parameter section"
        if "plan_report" in present:
            # "plan_report | all of the above": every per-site asset but the mission files (a sibling export)
            served_lineage = _closure({a: d - params for a, d in served.items()})["plan_report"]
            assert present - {"plan_report", "flight_mission"} <= served_lineage
            assert "plan_report" in served["flight_mission"]
        children_of_route = {a for a, deps in served.items() if "route_params" in deps}
        assert children_of_route <= ROUTE_SCOPE

        # 2. after planning nothing of alpha is stale or missing; beta's unplanned assets are missing
        before_alpha = _stale(gql, "alpha")
        assert set(before_alpha.values()) == {"FRESH"}, before_alpha
        before_beta = _stale(gql, "beta")
        assert before_beta["proxy_mesh"] == "FRESH" and before_beta["plane_segments"] == "MISSING"

        # 3. the daemon runs the automation sensor (site sensor stopped: the test observes itself)
        site_sensor = gql(SENSOR_QUERY, selector={**LOCATION, "sensorName": "site_sensor"})["sensorOrError"]
        assert site_sensor["__typename"] == "Sensor", site_sensor
        stopped = gql(STOP_SENSOR, id=site_sensor["sensorState"]["id"])["stopSensor"]
        assert stopped["__typename"] == "StopSensorMutationResult", stopped
        automation = {**LOCATION, "sensorName": "semplan_automation"}
        daemon = _spawn([str(VENV_BIN / "dagster-daemon"), "run", "-w", "workspace.yaml"], env, tmp_path / "daemon.log")
        # eager() reacts to updates after its first evaluation (and not to what was already missing, e.g. beta's
        # unplanned assets), so the parameter change comes after the first tick
        first = _wait(lambda: _ticks(gql, automation), 150, "the automation sensor's first tick", step=2.0)
        assert all(not t["runIds"] for t in first), f"nothing was stale, yet the sensor requested {first}"

        # 4. change alpha's [skyview] section and record the observation as the site sensor does
        toml = Path(env["SEMPLAN_SITES_DIR"]) / "alpha" / "site.toml"
        toml.write_text(toml.read_text() + "\n[skyview]\nmin_ratio = 0.6\n")
        cursor = instance.event_log_storage.get_maximum_record_id()
        all_keys = list(defs.resolve_asset_graph().get_all_asset_keys())
        assert observe_site(instance, sites["alpha"]) == ["skyview_params"]
        graph = defs.resolve_asset_graph()
        skyview = dg.AssetKey("skyview_params")
        # Dagster reports STALE for the assets whose own input changed (their stale cause names it);
        # their descendants stay FRESH until those re-run, and then eager automation re-runs them too.
        expected_stale = {k.to_user_string() for k in graph.get_all_asset_keys()
                          if graph.get(k).is_materializable and skyview in graph.get(k).parent_keys}
        expected_runs = {k.to_user_string() for k in graph.get_all_asset_keys()
                         if graph.get(k).is_materializable and skyview in graph.get_ancestor_asset_keys(k)}
        assert expected_stale == {"sky_view_ratios", "coverage_closure"}   # the closure runs the sky-view test too
        assert "safe_viewpoints" not in expected_runs and "viewpoints" not in expected_runs
        stale = _stale(gql, "alpha")
        assert {k for k, v in stale.items() if v == "STALE"} == expected_stale, stale
        assert {k for k, v in stale.items() if v == "FRESH"} == set(stale) - expected_stale, stale
        sky = next(n for n in _stale_nodes(gql, "alpha") if n["assetKey"]["path"] == ["sky_view_ratios"])
        assert [(c["key"]["path"], c["partitionKey"], c["category"]) for c in sky["staleCauses"]] == [
            (["skyview_params"], "alpha", "DATA")], sky["staleCauses"]
        assert _stale(gql, "beta") == before_beta

        # 5. the automation sensor's next ticks materialise the stale asset and what depends on it, for alpha
        def done():
            got = _materialized_since(instance, all_keys, cursor)
            return got if {a for a, _ in got} >= expected_runs else None

        _wait(done, 240, f"the automation sensor to materialise {sorted(expected_runs)}", step=2.0)
        # one more tick after that: with everything fresh the sensor must not request anything else
        settled = time.time()
        _wait(lambda: any(t["timestamp"] > settled for t in _ticks(gql, automation)), 90, "one more tick", 2.0)
        got = _materialized_since(instance, all_keys, cursor)
        assert sorted(set(got)) == sorted((a, "alpha") for a in expected_runs), got
        assert len(got) == len(expected_runs), f"an asset was materialised twice: {got}"
        assert set(_stale(gql, "alpha").values()) == {"FRESH"}, _stale(gql, "alpha")
        assert _stale(gql, "beta") == before_beta
    finally:
        if daemon is not None:
            _kill_group(daemon)
        _kill_group(web)
        instance.dispose()


def _ticks(gql: GraphQL, selector: dict) -> list[dict]:
    """The sensor's finished ticks, newest first."""
    sensor = gql(SENSOR_QUERY, selector=selector)["sensorOrError"]
    assert sensor["__typename"] == "Sensor", sensor
    return [t for t in sensor["sensorState"]["ticks"] if t["status"] in ("SUCCESS", "SKIPPED")]


def _closure(edges: dict[str, set[str]]) -> dict[str, set[str]]:
    """All ancestors of every asset in a parent map."""
    out: dict[str, set[str]] = {}

    def visit(node: str) -> set[str]:
        if node not in out:
            out[node] = set()
            for parent in edges.get(node, ()):
                out[node] |= {parent} | visit(parent)
        return out[node]

    for node in edges:
        visit(node)
    return out
