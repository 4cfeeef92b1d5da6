"""Flight mission export: MAVLink WPL, QGroundControl plan, DJI WPML and GeoJSON, per sortie."""

import dagster as dg
import pandas as pd

from semplan_dag.artifacts import ArrayBundle, FileBundle
from semplan_dag.defs.common import site_asset, site_partitions, versioned
from semplan_dag.sites import SiteStore
from semplan_ops.core.errors import InfeasiblePlanError, ParameterError


@site_asset(group="mission", params=("mission", "mission_settle", "site", "camera", "route", "checks"), ops=("mission.build", "mission.common", "mission.registry", "mission.waypoints", "mission.qgc_plan",
                 "mission.wpml", "mission.geojson", "core.geodesy", "route.rows"),
            deps=["plan_report"],
            # after the report and never past one of its failed blocking checks
            automation=dg.AutomationCondition.eager() & dg.AutomationCondition.all_deps_blocking_checks_passed(),
            description="Mission files a pilot can fly: mission.waypoints (QGC WPL 110), mission.plan, "
                        "mission.kmz (DJI WPML) per sortie, and route.geojson.")
def flight_mission(context: dg.AssetExecutionContext, sites: SiteStore, aco_route: pd.DataFrame,
                   energy_graph: ArrayBundle, proxy_mesh: ArrayBundle,
                   coverage_closure: ArrayBundle) -> dg.Output[FileBundle]:
    from semplan_ops.core.geodesy import LocalGeoref
    from semplan_ops.mission.build import build_missions, mission_files_markdown

    params = sites.params(context)
    # the views' targets, for the heading (region of interest) of each photo
    final_views = coverage_closure.tables["views"]
    targets = final_views[["view_id", "target_x", "target_y", "target_z"]].drop_duplicates("view_id")
    route = aco_route.drop(columns=[c for c in ("target_x", "target_y", "target_z") if c in aco_route])
    route = route.merge(targets, on="view_id", how="left", validate="many_to_one")
    try:
        georef = LocalGeoref.from_site(params.site, proxy_mesh["origin"])
        files, report = build_missions(route, energy_graph["home"], georef, params.mission, params.camera,
                                       speed_m_s=params.route.speed_m_s, photo_stop_s=params.route.photo_stop_s)
    except (ParameterError, InfeasiblePlanError) as exc:
        raise dg.Failure(description=f"mission files refused: {exc}") from exc
    report = {k: v for k, v in report.items() if k != "parts_per_sortie"}
    return versioned(FileBundle(files=files, attrs=report), files=sorted(files),
                     capture_items=dg.MetadataValue.json(report.get("n_capture_items", {})),
                     items_per_file=dg.MetadataValue.md(mission_files_markdown(report)),
                     pitch_clamped=int(report.get("n_pitch_clamped", 0)), georef=georef.kind)


@dg.asset_check(asset="flight_mission", partitions_def=site_partitions,
                description="The mission files fly as written, read by their consumers' parsers: each MAVLink "
                            "file within the item budget, every photo taken after its gimbal command and the "
                            "settle hold and at rest, distance triggers opened and closed, a land at home; every "
                            ".plan waypoint inside its fence by the margin; DJI placemarks >= 0.5 m apart with "
                            "their gimbal pitch set; every distance strip's photos (from the written path and spacing) "
                            "= its views; images = photo views in every format.")
def mission_files_fly_as_written(context: dg.AssetCheckExecutionContext, sites: SiteStore,
                                 flight_mission: FileBundle) -> dg.AssetCheckResult:
    from semplan_ops.mission.validate import check_mission_files

    params = sites.params(context).mission
    report = flight_mission.attrs
    problems, figures = check_mission_files(flight_mission.files, report["item_budget"], params.settle_s,
                                            params.fence_margin_m if params.geofence else None,
                                            n_views=report["n_views"])
    return dg.AssetCheckResult(passed=not problems, metadata={
        "problems": dg.MetadataValue.md("\n".join(f"- {p}" for p in problems[:30]) or "none"),
        "images": dg.MetadataValue.json(figures["n_images"]), "photo_views": int(report["n_views"]),
        "max_items": int(figures["max_items"]), "item_budget": int(report["item_budget"]),
        "min_inside_fence_m": figures["min_inside_fence_m"], "min_dji_spacing_m": figures["min_dji_spacing_m"]})
