"""Every definition loads, the asset graph has the DESIGN.md shape, and checks are partition-aware."""

from __future__ import annotations

import dagster as dg

from semplan_dag.definitions import build_definitions
from semplan_dag.sites import param_source_names

EXPECTED_EDGES = {
    "proxy_mesh": {"site_mesh", "mesh_params"},
    "plane_segments": {"proxy_mesh", "segmentation_params"},
    "segment_features": {"proxy_mesh", "plane_segments", "features_params"},
    "segmented_mesh": {"segment_features", "semantic_model", "classification_params"},
    "building_polygons": {"segmented_mesh", "proxy_mesh", "targets_params"},
    "terrain_polygons": {"segmented_mesh", "plane_segments", "targets_params"},
    "photo_targets": {"building_polygons", "terrain_polygons"},
    "dsm_shell": {"proxy_mesh", "safety_params"},
    "viewpoints_building": {"photo_targets", "viewpoints_params", "viewpoints_building_params"},
    "viewpoints_vegetation": {"photo_targets", "viewpoints_vegetation_params"},
    "viewpoints": {"viewpoints_building", "viewpoints_ground", "viewpoints_vegetation", "viewpoints_water"},
    "safe_viewpoints": {"viewpoints", "dsm_shell", "safety_params"},
    "sky_view_ratios": {"safe_viewpoints", "proxy_mesh", "skyview_params"},
    "coverage_closure": {"sky_view_ratios", "photo_targets", "proxy_mesh", "dsm_shell", "closure_params",
                         "segmented_mesh", "report_samples_params"},
    "energy_graph": {"coverage_closure", "dsm_shell", "route_params"},
    "aco_route": {"energy_graph", "route_params"},
}


def test_definitions_load_and_validate():
    defs = build_definitions()
    dg.Definitions.validate_loadable(defs)
    graph = defs.resolve_asset_graph()
    keys = {k.to_user_string() for k in graph.get_all_asset_keys()}
    assert {"site_mesh", *param_source_names(), *EXPECTED_EDGES} <= keys
    for asset, parents in EXPECTED_EDGES.items():
        actual = {p.to_user_string() for p in graph.get(dg.AssetKey(asset)).parent_keys}
        assert parents <= actual, f"{asset}: missing parents {parents - actual}"


def test_every_site_asset_is_partitioned_eager_and_versioned():
    defs = build_definitions()
    graph = defs.resolve_asset_graph()
    for key in graph.materializable_asset_keys:
        node = graph.get(key)
        assert node.automation_condition is not None, key
        assert node.code_version, key
        if key.to_user_string() != "semantic_model":
            assert node.partitions_def is not None and node.partitions_def.name == "site", key


def test_sensors_run_by_default():
    defs = build_definitions()
    statuses = {s.name: s.default_status for s in defs.sensors}
    assert statuses["site_sensor"] == dg.DefaultSensorStatus.RUNNING
    assert statuses["semplan_automation"] == dg.DefaultSensorStatus.RUNNING


def test_code_versions_follow_the_import_graph():
    from semplan_dag.defs.common import ops_closure, ops_code_version, ops_imports

    # classify imports labels at module level; the semantic model's code version covers it
    assert "semplan_ops.core.labels" in ops_closure("segmentation.classify")
    assert "semplan_ops.core.labels" in ops_imports("semplan_ops.segmentation.classify")
    assert ops_code_version("segmentation.classify") != ops_code_version("segmentation.features")
    graph = build_definitions().resolve_asset_graph()
    assert graph.get(dg.AssetKey("semantic_model")).code_version == ops_code_version(
        "segmentation.classify", "segmentation.features", "segmentation.planes", "synthetic.generator")


def test_no_import_cycle_function_level_imports_included():
    """semplan_dag and semplan_ops modules import each other without a cycle, counting imports inside
    functions (read from the sources with ast)."""
    import ast
    from pathlib import Path

    import networkx as nx

    root = Path(__file__).resolve().parents[2]
    modules = {}
    for package in ("semplan_dag", "semplan_ops"):
        for path in (root / package).rglob("*.py"):
            parts = path.relative_to(root).with_suffix("").parts
            modules[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    graph = nx.DiGraph()
    for name, path in modules.items():
        for node in ast.walk(ast.parse(path.read_text())):
            targets = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
                targets = [node.module, *(f"{node.module}.{a.name}" for a in node.names)]
            for target in targets:
                if target in modules and target != name and not name.startswith(f"{target}."):
                    graph.add_edge(name, target)
    cycles = list(nx.simple_cycles(graph))
    assert not cycles, cycles[:5]


def test_energy_graph_reads_only_the_settle_time_of_the_mission_section(tmp_path):
    from semplan_dag.sites import param_versions

    graph = build_definitions().resolve_asset_graph()
    parents = {k: {p.to_user_string() for p in graph.get(dg.AssetKey(k)).parent_keys}
               for k in ("energy_graph", "flight_mission")}
    assert "mission_settle_params" in parents["energy_graph"] and "mission_params" not in parents["energy_graph"]
    assert {"mission_params", "mission_settle_params"} <= parents["flight_mission"]
    versions = {}
    for name, text in (("default", ""), ("px4", '[mission]\nautopilot = "px4"\n'), ("settle", "[mission]\nsettle_s = 0.5\n")):
        (tmp_path / f"{name}.toml").write_text(text)
        versions[name] = param_versions(tmp_path / f"{name}.toml")
    changed = {name: {k for k in versions["default"] if versions[name][k] != versions["default"][k]}
               for name in ("px4", "settle")}
    # another autopilot re-writes the files only; another settle time also re-routes
    assert changed == {"px4": {"mission_params"}, "settle": {"mission_settle_params"}}
