"""Plan evaluation (§4, measured): the two baselines, the evaluation of each plan's views (cached:
coverage depends on the photo poses, not on the flight order), the baselines' routes, and the report.
The blocking checks that guard the mission files are in `checks.py`. The evaluator, the route figures and
the report writers are imported by the steps that use them (a plan that runs none of them, e.g. a
[mission] change, imports none of open3d, numba or plotly)."""

import base64
import json

import dagster as dg
import numpy as np
import pandas as pd

from semplan_dag.artifacts import ArrayBundle, FileBundle
from semplan_dag.convert import bundle_to_mesh, bundle_to_shell
from semplan_dag.defs.common import SIDE_LANE, site_asset, versioned
from semplan_dag.defs.semantics import training_data
from semplan_dag.sites import SITE_MESH, SiteStore, param_source_names
from semplan_ops.evaluation.baseline_kinds import BASELINE_KINDS

#: Parameter groups the evaluation of a set of views reads.
EVALUATION_PARAMS = ("report", "report_samples", "viewpoints", "camera")
#: Parameter groups a baseline's views read: never [route], so a route change keeps them.
BASELINE_PARAMS = ("viewpoints", "camera", "safety", "report", "report_samples")


def evaluation_labels(mesh, segmented_mesh: ArrayBundle) -> np.ndarray:
    """Labels the evaluator scores coverage by: the mesh's ground truth when it has one (the same for
    every plan, independent of our classifier), else the planner's own segmentation."""
    return mesh.gt_labels if mesh.gt_labels is not None else segmented_mesh["face_labels"]


def _evaluate(context, sites: SiteStore, proxy_mesh: ArrayBundle, segmented_mesh: ArrayBundle,
              dsm_shell: ArrayBundle, photos: pd.DataFrame, kind: str = "plan") -> dg.Output[dict]:
    from semplan_ops.evaluation.baselines import baseline_scoring_params
    from semplan_ops.evaluation.evaluate import evaluate_views, surface_samples
    from semplan_ops.safety.shell import ShellCollider
    from semplan_ops.viewpoints.reconstructability import MeshRaycaster

    params = sites.params(context)
    mesh = bundle_to_mesh(proxy_mesh)
    scoring = params.viewpoints if kind == "plan" else baseline_scoring_params(kind, params.viewpoints, params.report)
    figures = evaluate_views(mesh.vertices, mesh.faces, evaluation_labels(mesh, segmented_mesh), photos,
                             scoring, params.camera, params.report,
                             ShellCollider(bundle_to_shell(dsm_shell)), MeshRaycaster(mesh.vertices, mesh.faces),
                             surface_samples(mesh.vertices, mesh.faces, params.report.samples_per_m2))
    return versioned(figures, n_images=figures["n_images"],
                     **{f"coverage_{k}": float(v) for k, v in figures["coverage_by_class"].items()})


@site_asset(group="report", params=EVALUATION_PARAMS, ops=("evaluation.evaluate",), tags=SIDE_LANE,
            description="Coverage (reconstructability), GSD and clearance of the plan's final views, measured "
                        "by the evaluator from the poses; independent of the flight order, so a route change "
                        "keeps it.")
def plan_coverage(context: dg.AssetExecutionContext, sites: SiteStore, proxy_mesh: ArrayBundle,
                  segmented_mesh: ArrayBundle, dsm_shell: ArrayBundle,
                  coverage_closure: ArrayBundle) -> dg.Output[dict]:
    return _evaluate(context, sites, proxy_mesh, segmented_mesh, dsm_shell, coverage_closure.tables["views"])


def _site_home(params, mesh, face_labels, collider) -> np.ndarray:
    from semplan_ops.route.energy import check_home
    from semplan_ops.route.sorties import home_point

    return check_home(home_point(mesh.vertices, mesh.faces, face_labels, collider.shell, params.site.takeoff,
                                 mesh.origin), collider)


def _baseline_assets(kind: str, description: str):
    @site_asset(name=f"baseline_{kind}", group="report", params=BASELINE_PARAMS,
                ops=("evaluation.baselines",), description=description, tags=SIDE_LANE)
    def views(context: dg.AssetExecutionContext, sites: SiteStore, proxy_mesh: ArrayBundle,
              segmented_mesh: ArrayBundle, dsm_shell: ArrayBundle) -> dg.Output[pd.DataFrame]:
        from semplan_ops.evaluation.baselines import baseline_views
        from semplan_ops.safety.shell import ShellCollider

        mesh = bundle_to_mesh(proxy_mesh)
        kept, generated = baseline_views(kind, mesh.vertices, mesh.faces, evaluation_labels(mesh, segmented_mesh),
                                         sites.params(context), ShellCollider(bundle_to_shell(dsm_shell)))
        return versioned(kept, views_generated=generated, views_kept=len(kept))

    @site_asset(name=f"baseline_{kind}_coverage", group="report", params=EVALUATION_PARAMS,
                ops=("evaluation.evaluate",), ins={"baseline": dg.AssetIn(f"baseline_{kind}")}, tags=SIDE_LANE,
                description=f"The {kind} baseline's views measured by the same evaluator as the plan"
                            + (" (scored at its own flying distance)." if kind == "oblique" else "."))
    def coverage(context: dg.AssetExecutionContext, sites: SiteStore, proxy_mesh: ArrayBundle,
                 segmented_mesh: ArrayBundle, dsm_shell: ArrayBundle, baseline: pd.DataFrame) -> dg.Output[dict]:
        return _evaluate(context, sites, proxy_mesh, segmented_mesh, dsm_shell, baseline, kind)

    @site_asset(name=f"baseline_{kind}_route", group="report", params=("safety", "site", "camera"),
                ops=("route.sorties", "route.energy", "route.aco", "evaluation.evaluate", "evaluation.baseline_kinds"),
                ins={"baseline": dg.AssetIn(f"baseline_{kind}")}, tags=SIDE_LANE,
                description=f"The {kind} baseline flown from the plan's home over the same shell with the paper's "
                            "vehicle and route settings (`baseline_kinds.BASELINE_ROUTE`): a fixed reference that a [route] "
                            "change does not re-fly.")
    def route(context: dg.AssetExecutionContext, sites: SiteStore, proxy_mesh: ArrayBundle,
              segmented_mesh: ArrayBundle, dsm_shell: ArrayBundle, baseline: pd.DataFrame) -> dg.Output[ArrayBundle]:
        from semplan_ops.evaluation.baseline_kinds import BASELINE_ROUTE
        from semplan_ops.evaluation.evaluate import evaluate_route
        from semplan_ops.route.sorties import route_views
        from semplan_ops.safety.shell import ShellCollider
        from semplan_ops.viewpoints.reconstructability import MeshRaycaster

        params = sites.params(context)
        mesh = bundle_to_mesh(proxy_mesh)
        collider = ShellCollider(bundle_to_shell(dsm_shell))
        home = _site_home(params, mesh, segmented_mesh["face_labels"], collider)
        planned = route_views(baseline, collider, home, params.safety.d_safe, BASELINE_ROUTE, params.camera)
        summary = {k: v for k, v in planned.summary.items() if isinstance(v, (int, float, list))}
        table = planned.table
        # the energy graph (~90 MB for the geometric baseline of a 147k-face site) is not needed past here:
        # let it go before the ray caster's scene is built (issue 18)
        del planned
        # the flight's figures (energy, path, leg clearances) are measured here, once: the report reads them
        figures = evaluate_route(table, summary, MeshRaycaster(mesh.vertices, mesh.faces), collider)
        return versioned(ArrayBundle(arrays={}, attrs={"summary": summary, "figures": figures},
                                     tables={"route": table}),
                         **{k: v for k, v in summary.items() if isinstance(v, (int, float))})

    return [views, coverage, route]


baseline_assets = [
    *_baseline_assets("geometric", "Geometry-only baseline (like Metashape's Plan Mission): views over the whole "
                                   "proxy surface at the building distance, same overlaps and shell."),
    *_baseline_assets("oblique", "Oblique photogrammetry baseline: a grid at a fixed altitude with nadir plus four "
                                 "oblique directions (§4.2.2)."),
]


@site_asset(group="report", params=("report", "report_samples"), ops=("evaluation.report",), tags=SIDE_LANE,
            description="The mesh as the report draws it: a copy decimated by class (at most "
                        "evaluation.report.SCENE_MAX_FACES faces) for the 3D view and the top-view class map, by the "
                        "evaluation labels. Made once per mesh and labels: a route or mission change "
                        "re-draws the report without decimating the mesh again.")
def report_scene(context: dg.AssetExecutionContext, proxy_mesh: ArrayBundle,
                 segmented_mesh: ArrayBundle) -> dg.Output[ArrayBundle]:
    from semplan_ops.evaluation.report import ReportScene

    mesh = bundle_to_mesh(proxy_mesh)
    scene = ReportScene.of_mesh(mesh.vertices, mesh.faces, evaluation_labels(mesh, segmented_mesh))
    arrays = {"vertices": scene.vertices, "faces": scene.faces, "labels": scene.labels,
              "class_grid": scene.class_grid}
    return versioned(ArrayBundle(arrays=arrays, attrs={"x0": scene.x0, "y0": scene.y0, "cell_m": scene.cell_m}),
                     faces=len(scene.faces))


def bundle_to_scene(bundle: ArrayBundle):
    """The `report_scene` artifact as an evaluation.report.ReportScene."""
    from semplan_ops.evaluation.report import ReportScene

    return ReportScene(vertices=bundle["vertices"], faces=bundle["faces"], labels=bundle["labels"],
                       class_grid=bundle["class_grid"], x0=float(bundle.attrs["x0"]), y0=float(bundle.attrs["y0"]),
                       cell_m=float(bundle.attrs["cell_m"]))


def _stage_seconds(instance: dg.DagsterInstance, site: str) -> dict[str, float]:
    """Duration of each asset's latest materialization for this site, from the event log."""
    seconds: dict[str, float] = {}
    latest: dict[str, str] = {}
    # source assets are observed, never materialized: no step to time
    sources = {SITE_MESH, training_data.key.to_user_string(), *param_source_names()}
    for record in instance.get_asset_records():
        key = record.asset_entry.asset_key
        if key.to_user_string() in sources:
            continue
        partition = None if key.path[0] == "semantic_model" else site
        last = record.asset_entry.last_materialization_record
        if last is None or last.event_log_entry.dagster_event.partition != partition:
            # the asset's latest materialization (one query for all assets) is of another site: ask for this one
            result = instance.fetch_materializations(
                dg.AssetRecordsFilter(asset_key=key, asset_partitions=[partition] if partition else None), limit=1)
            last = result.records[0] if result.records else None
        if last is not None:
            latest[key.to_user_string()] = last.event_log_entry.run_id
    durations = _step_seconds(instance, set(latest.values()))
    for key, run_id in latest.items():
        step = dg.AssetKey.from_user_string(key).to_python_identifier()
        if step in durations[run_id]:
            seconds[key] = round(durations[run_id][step], 3)
    return seconds


def _step_seconds_key(run_id: str) -> str:
    return f"semplan/step_seconds/{run_id}"


def _step_seconds(instance: dg.DagsterInstance, run_ids: set[str]) -> dict[str, dict[str, float]]:
    """run id -> {step key: duration s} of its successful steps. A finished run's durations are read from its
    event log once and then kept in the instance's key-value store: every report after a re-plan reads the
    steps of the earlier runs that made its inputs, and opening each run's event log costs more than the
    report's own queries."""
    from dagster._core.events import DagsterEventType

    cached = instance.run_storage.get_cursor_values({_step_seconds_key(r) for r in run_ids})
    found = {r: json.loads(cached[_step_seconds_key(r)]) for r in run_ids if cached.get(_step_seconds_key(r))}
    missing = run_ids - found.keys()
    if not missing:
        return found
    finished = {r.dagster_run.run_id for r in instance.get_run_records(dg.RunsFilter(run_ids=list(missing)))
                if r.dagster_run.is_finished}
    keep = {}
    for run_id in missing:
        found[run_id] = {e.dagster_event.step_key: e.dagster_event.event_specific_data.duration_ms / 1000.0
                         for e in instance.all_logs(run_id, of_type=DagsterEventType.STEP_SUCCESS)}
        if run_id in finished:
            keep[_step_seconds_key(run_id)] = json.dumps(found[run_id])
    if keep:
        instance.run_storage.set_cursor_values(keep)
    return found


@site_asset(group="report", params=("report", "report_samples", "route", "site", "viewpoints", "checks"),
            ops=("evaluation.evaluate", "evaluation.report", "evaluation.report_html", "evaluation.report_template",
                 "evaluation.completeness"),
            ins={**{f"baseline_{k}_coverage": dg.AssetIn() for k in BASELINE_KINDS},
                 **{f"baseline_{k}_route": dg.AssetIn() for k in BASELINE_KINDS}},
            description="The plan measured against both baselines with one evaluator (coverage by "
                        "reconstructability, GSD, clearance, images, energy): report.json and report.html. "
                        "Coverage comes from the cached view evaluations; only the routes are measured here.")
def plan_report(context: dg.AssetExecutionContext, sites: SiteStore, proxy_mesh: ArrayBundle,
                segmented_mesh: ArrayBundle, dsm_shell: ArrayBundle, coverage_closure: ArrayBundle,
                building_polygons: pd.DataFrame, aco_route: pd.DataFrame, energy_graph: ArrayBundle,
                plan_coverage: dict, report_scene: ArrayBundle, **baselines) -> dg.Output[FileBundle]:
    from semplan_ops.core.geodesy import LocalGeoref
    from semplan_ops.evaluation.baseline_kinds import BASELINE_ROUTE
    from semplan_ops.evaluation.completeness import plan_completeness
    from semplan_ops.evaluation.evaluate import combine_figures, compare, evaluate_route, route_photo_ids
    from semplan_ops.evaluation.report import report_figures_png, report_json, report_markdown
    from semplan_ops.evaluation.report_html import report_html
    from semplan_ops.route.energy import EnergyModel
    from semplan_ops.route.sorties import route_summary
    from semplan_ops.safety.shell import ShellCollider
    from semplan_ops.viewpoints.reconstructability import MeshRaycaster

    params = sites.params(context)
    mesh = bundle_to_mesh(proxy_mesh)
    labels = evaluation_labels(mesh, segmented_mesh)
    scene = bundle_to_scene(report_scene)
    raycaster = MeshRaycaster(mesh.vertices, mesh.faces)
    collider = ShellCollider(bundle_to_shell(dsm_shell))
    final_views = coverage_closure.tables["views"]
    flown = route_photo_ids(aco_route)
    if flown != plan_coverage["view_ids"]:
        # the route photographs a different set than the final views: measure the flown set
        context.log.warning(f"the route flies {len(flown)} photos of {len(plan_coverage['view_ids'])} final views: "
                            "coverage re-measured for the flown photos")
        plan_coverage = _evaluate(context, sites, proxy_mesh, segmented_mesh, dsm_shell,
                                  final_views[final_views["view_id"].isin(flown)]).value
    summary = route_summary(aco_route, energy_graph["home"], EnergyModel.from_params(params.route))
    plan = combine_figures(plan_coverage, evaluate_route(aco_route, summary, raycaster, collider))
    compared = {kind: combine_figures(baselines[f"baseline_{kind}_coverage"],
                                      baselines[f"baseline_{kind}_route"].attrs["figures"])
                for kind in BASELINE_KINDS}
    comparison = compare(plan, compared)
    # the paper's distance-proportional energy (§3.6), the same model for every plan
    paper = EnergyModel.from_params(params.route)
    comparison["paper_energy_wh"] = float(paper.paper_energy_j(plan["path_length_m"]) / 3600.0)
    for kind, figures in compared.items():
        comparison["baselines"][kind]["figures"]["paper_energy_wh"] = float(
            paper.paper_energy_j(figures["path_length_m"]) / 3600.0)
    comparison["comparison_lines"].append(
        f"note: oblique coverage is scored with d_max = {params.viewpoints.d_max_factor:g} x its "
        f"{params.report.oblique_altitude_m:g} m flying distance (reconstructable at its coarser GSD); the "
        f"plan and the geometric baseline with d_max = {params.viewpoints.d_max_factor:g} x each class's distance")
    comparison["comparison_lines"].append(
        "note: the baselines are flown with the paper's vehicle and route settings ([route] defaults, a smaller "
        f"ant colony: {BASELINE_ROUTE.aco_ants} ants, {BASELINE_ROUTE.aco_stall_iterations} stall iterations), "
        "whatever this site's [route] says")
    report = report_json(plan, comparison, _stage_seconds(context.instance, context.partition_key))
    report["comparison_lines"] = comparison.get("comparison_lines", [])
    report.update(plan_completeness(building_polygons, coverage_closure.attrs["summary"],
                                    coverage_closure.tables["patches"], mesh.origin,
                                    params.report.building_coverage_min))
    html = report_html(plan, comparison, mesh.vertices, mesh.faces, labels, final_views, aco_route,
                       site_name=context.partition_key, home=energy_graph["home"],
                       georef=LocalGeoref.from_site(params.site, mesh.origin), speed_m_s=params.route.speed_m_s,
                       photo_stop_s=params.route.photo_stop_s, completeness=report, origin=mesh.origin, scene=scene)
    # a preview for the Dagster UI (840 x 660 px): the report itself is report.html
    png = report_figures_png(plan, comparison, mesh.vertices, mesh.faces, labels, final_views, aco_route, dpi=60,
                             scene=scene)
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
