"""Photography targets (§3.4.1): Polyfit building models, non-building outlines, point/line/surface targets."""


import dagster as dg
import numpy as np
import pandas as pd

from semplan_dag.artifacts import ArrayBundle
from semplan_dag.convert import bundle_to_mesh
from semplan_dag.defs.common import SIDE_LANE, site_asset, table_preview, versioned
from semplan_dag.sites import SiteStore


@site_asset(group="targets", params=("targets",), ops=("targets.polyfit",),
            description="Lightweight closed polygonal building models (Polyfit, Nan & Wonka 2017), one per building.")
def building_polygons(context: dg.AssetExecutionContext, sites: SiteStore, proxy_mesh: ArrayBundle,
                      segmented_mesh: ArrayBundle) -> dg.Output[pd.DataFrame]:
    from semplan_ops.targets.polyfit import building_summary, buildings_line, reconstruct_buildings

    mesh = bundle_to_mesh(proxy_mesh)
    table, reports = reconstruct_buildings(mesh.vertices, mesh.faces, segmented_mesh["face_labels"],
                                           sites.params(context).targets)
    status = pd.DataFrame(reports)
    if not len(status):
        context.log.warning("no building regions: the site plans without building targets")
    return versioned(
        table, buildings=int(table["building_id"].nunique()) if len(table) else 0, faces=len(table),
        regions=len(status),
        skipped=int((status["status"] != "ok").sum()) if len(status) else 0,
        # connected building faces below the [targets] area / height thresholds: not modelled, listed in per_building
        regions_rejected=int((status["building_id"] < 0).sum()) if len(status) else 0,
        regions_rejected_m2=float(status.loc[status["building_id"] < 0, "footprint_m2"].sum()) if len(status) else 0.0,
        models=dg.MetadataValue.json(table.groupby("building_id")["model"].first().value_counts().to_dict()
                                     if len(table) else {}),
        summary=buildings_line(building_summary(table), mesh.origin),
        simplified=int(status["simplified"].sum()) if len(status) and "simplified" in status else 0,
        per_building=dg.MetadataValue.md(status.to_markdown(index=False) if len(status) else "(no building regions)"),
    )


@site_asset(group="targets", params=("targets",), ops=("targets.outlines",), tags=SIDE_LANE,
            description="Non-building plane segments as simplified polygons (alpha shape + Douglas-Peucker).")
def terrain_polygons(context: dg.AssetExecutionContext, sites: SiteStore, proxy_mesh: ArrayBundle,
                     plane_segments: ArrayBundle, segmented_mesh: ArrayBundle) -> dg.Output[pd.DataFrame]:
    from semplan_ops.targets.outlines import terrain_polygons as compute_terrain_polygons

    mesh = bundle_to_mesh(proxy_mesh)
    table = compute_terrain_polygons(mesh.vertices, mesh.faces, plane_segments["face_segment"],
                                     plane_segments.tables["segments"], segmented_mesh["face_labels"],
                                     sites.params(context).targets)
    counts = table["class"].value_counts().to_dict() if len(table) else {}
    return versioned(table, polygons=len(table), **{f"polygons_{k}": int(v) for k, v in counts.items()},
                     area_m2=float(table["area_m2"].sum()) if len(table) else 0.0)


@site_asset(group="targets", params=("targets",), ops=("targets.decomposition",),
            description="Point / line / surface photography targets of every class.")
def photo_targets(context: dg.AssetExecutionContext, sites: SiteStore, building_polygons: pd.DataFrame,
                  terrain_polygons: pd.DataFrame) -> dg.Output[pd.DataFrame]:
    from semplan_ops.targets.decomposition import photo_targets as decompose_targets

    table = decompose_targets(building_polygons, terrain_polygons, sites.params(context).targets)
    counts = table.groupby(["class", "kind"]).size() if len(table) else pd.Series(dtype=int)
    return versioned(table, targets=len(table),
                     **{f"{c}_{k}": int(n) for (c, k), n in counts.items()},
                     preview=table_preview(table.drop(columns=["geometry"])))
