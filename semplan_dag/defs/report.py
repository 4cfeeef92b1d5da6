"""Plan evaluation (§4, measured): the two baselines, the report, and the blocking checks that guard
the mission files."""

import base64
import json

import dagster as dg
import numpy as np
import pandas as pd

from semplan_dag.artifacts import ArrayBundle, FileBundle
from semplan_dag.convert import bundle_to_mesh, bundle_to_shell
from semplan_dag.defs.common import site_asset, versioned
from semplan_dag.sites import SiteStore
from semplan_ops.evaluation.baselines import geometric_viewpoints, oblique_scoring_params, oblique_viewpoints
from semplan_ops.route.energy import EnergyModel
from semplan_ops.evaluation.evaluate import compare, evaluate_plan, surface_samples
from semplan_ops.viewpoints.reconstructability import MeshRaycaster
from semplan_ops.core.geodesy import LocalGeoref
from semplan_ops.evaluation.report import report_figures_png, report_html, report_json, report_markdown
from semplan_ops.evaluation.completeness import completeness_html, plan_completeness
from semplan_ops.route.sorties import route_summary, route_views
from semplan_ops.safety.shell import ShellCollider, adjust_viewpoints

BASELINE_PARAMS = ("viewpoints", "camera", "safety", "route", "report")


def evaluation_labels(mesh, segmented_mesh: ArrayBundle) -> np.ndarray:
    """Labels the evaluator scores coverage by: the mesh's ground truth when it has one (the same for
    every plan, independent of our classifier), else the planner's own segmentation."""
    return mesh.gt_labels if mesh.gt_labels is not None else segmented_mesh["face_labels"]


def _baseline(kind: str, context, sites: SiteStore, proxy_mesh: ArrayBundle, segmented_mesh: ArrayBundle,
              dsm_shell: ArrayBundle, energy_graph: ArrayBundle) -> dg.Output[ArrayBundle]:
    params = sites.params(context.partition_key)
    mesh = bundle_to_mesh(proxy_mesh)
    labels = evaluation_labels(mesh, segmented_mesh)
    if kind == "geometric":
        views = geometric_viewpoints(mesh.vertices, mesh.faces, params.viewpoints, params.camera, face_labels=labels,
                                     report=params.report)
    else:
        views = oblique_viewpoints(mesh.vertices, mesh.faces, params.report, params.viewpoints, params.camera,
                                   face_labels=labels, raycaster=MeshRaycaster(mesh.vertices, mesh.faces))
    collider = ShellCollider(bundle_to_shell(dsm_shell))
    safe = adjust_viewpoints(views, collider, params.safety)
    kept = safe[safe["safety_status"] != "dropped"].reset_index(drop=True)
    planned = route_views(kept, collider, energy_graph["home"], params.safety.d_safe, params.route, params.camera)
    summary = {k: v for k, v in planned.summary.items() if isinstance(v, (int, float, list))}
    bundle = ArrayBundle(arrays={}, attrs={"summary": summary}, tables={"viewpoints": kept, "route": planned.table})
    return versioned(bundle, views_generated=len(views), views_kept=len(kept),
                     **{k: v for k, v in summary.items() if isinstance(v, (int, float))})


def _baseline_asset(kind: str, description: str):
    @site_asset(name=f"baseline_{kind}", group="report", params=BASELINE_PARAMS, ops=("evaluation.baselines", "route.sorties", "safety.shell"),
                description=description)
    def _asset(context: dg.AssetExecutionContext, sites: SiteStore, proxy_mesh: ArrayBundle,
               segmented_mesh: ArrayBundle, dsm_shell: ArrayBundle,
               energy_graph: ArrayBundle) -> dg.Output[ArrayBundle]:
        return _baseline(kind, context, sites, proxy_mesh, segmented_mesh, dsm_shell, energy_graph)

    return _asset


baseline_geometric = _baseline_asset(
    "geometric", "Geometry-only baseline (like Metashape's Plan Mission): views over the whole proxy surface "
                 "at the building distance, same overlaps, shell and solver.")
baseline_oblique = _baseline_asset(
    "oblique", "Oblique photogrammetry baseline: a grid at a fixed altitude with nadir plus four oblique "
               "directions (§4.2.2).")


def _stage_seconds(instance: dg.DagsterInstance, site: str) -> dict[str, float]:
    """Duration of each asset's latest materialization for this site, from the event log."""
    from dagster._core.events import DagsterEventType

    seconds: dict[str, float] = {}
    durations: dict[str, dict[str, float]] = {}
    for key in instance.get_asset_keys():
        partitions = None if key.path[0] == "semantic_model" else [site]
        result = instance.fetch_materializations(dg.AssetRecordsFilter(asset_key=key, asset_partitions=partitions),
                                                 limit=1)
        if not result.records:
            continue
        run_id = result.records[0].event_log_entry.run_id
        if run_id not in durations:
            durations[run_id] = {
                e.dagster_event.step_key: e.dagster_event.event_specific_data.duration_ms / 1000.0
                for e in instance.all_logs(run_id, of_type=DagsterEventType.STEP_SUCCESS)}
        step = key.to_python_identifier()
        if step in durations[run_id]:
            seconds[key.to_user_string()] = round(durations[run_id][step], 3)
    return seconds


@site_asset(group="report", params=("report", "viewpoints", "camera", "route"), ops=("evaluation.evaluate", "evaluation.report"),
            description="The plan measured against both baselines with one evaluator (coverage by "
                        "reconstructability, GSD, clearance, images, energy): report.json and report.html.")
def plan_report(context: dg.AssetExecutionContext, sites: SiteStore, proxy_mesh: ArrayBundle,
                segmented_mesh: ArrayBundle, dsm_shell: ArrayBundle, coverage_closure: ArrayBundle,
                building_polygons: pd.DataFrame, aco_route: pd.DataFrame, energy_graph: ArrayBundle, baseline_geometric: ArrayBundle,
                baseline_oblique: ArrayBundle) -> dg.Output[FileBundle]:
    params = sites.params(context.partition_key)
    mesh = bundle_to_mesh(proxy_mesh)
    labels = evaluation_labels(mesh, segmented_mesh)
    raycaster = MeshRaycaster(mesh.vertices, mesh.faces)
    collider = ShellCollider(bundle_to_shell(dsm_shell))
    samples = surface_samples(mesh.vertices, mesh.faces, params.report.samples_per_m2)
    model = EnergyModel.from_params(params.route)

    def score(views, route, summary, viewpoint_params=params.viewpoints):
        return evaluate_plan(mesh.vertices, mesh.faces, labels, views, route, summary, viewpoint_params,
                             params.camera, params.report, collider, raycaster, samples)

    final_views = coverage_closure.tables["views"]
    plan = score(final_views, aco_route, route_summary(aco_route, energy_graph["home"], model))
    # The oblique flight is scored at its own distance (else its coverage is 0 by construction).
    baselines = {"geometric": score(baseline_geometric.tables["viewpoints"], baseline_geometric.tables["route"],
                                    baseline_geometric.attrs["summary"]),
                 "oblique": score(baseline_oblique.tables["viewpoints"], baseline_oblique.tables["route"],
                                  baseline_oblique.attrs["summary"],
                                  oblique_scoring_params(params.viewpoints, params.report))}
    comparison = compare(plan, baselines)
    comparison["comparison_lines"].append(
        f"note: oblique coverage is scored with d_max = {params.viewpoints.d_max_factor:g} x its "
        f"{params.report.oblique_altitude_m:g} m flying distance (reconstructable at its coarser GSD); the "
        f"plan and the geometric baseline with d_max = {params.viewpoints.d_max_factor:g} x each class's distance")
    report = report_json(plan, comparison, _stage_seconds(context.instance, context.partition_key))
    report["comparison_lines"] = comparison.get("comparison_lines", [])
    report.update(plan_completeness(building_polygons, coverage_closure.attrs["summary"],
                                    coverage_closure.tables["patches"], mesh.origin,
                                    params.report.building_coverage_min))
    html = report_html(plan, comparison, mesh.vertices, mesh.faces, labels, final_views, aco_route,
                       site_name=context.partition_key, home=energy_graph["home"],
                       georef=LocalGeoref.from_site(params.site, mesh.origin), speed_m_s=params.route.speed_m_s,
                       photo_stop_s=params.route.photo_stop_s)
    html = html.replace("</body>", completeness_html(report) + "</body>", 1)
    png = report_figures_png(plan, comparison, mesh.vertices, mesh.faces, labels, final_views, aco_route)
    files = {"report.json": json.dumps(report, indent=1, default=_plain).encode(), "report.html": html.encode()}
    image = f"![plan](data:image/png;base64,{base64.b64encode(png).decode()})"
    return versioned(FileBundle(files=files, attrs={"coverage_by_class": plan["coverage_by_class"],
                                                    "under_target": report["under_target"]}),
                     comparison=dg.MetadataValue.md(report_markdown(plan, comparison)),
                     figures=dg.MetadataValue.md(image), n_images=int(plan["n_images"]),
                     energy_wh=float(plan["energy_wh"]),
                     **{f"coverage_{k}": float(v) for k, v in plan["coverage_by_class"].items()})


def _plain(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(type(o).__name__)
