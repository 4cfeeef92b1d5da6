"""Coverage closure (issue 14): views added where the final safe views leave reconstructability holes."""

import dagster as dg
import pandas as pd

from semplan_dag.artifacts import ArrayBundle
from semplan_dag.convert import building_heights, bundle_to_mesh, bundle_to_shell
from semplan_dag.defs.common import site_asset, table_preview, versioned
from semplan_dag.sites import SiteStore
from semplan_ops.core.labels import PHOTO_CLASSES


@site_asset(group="safety", params=("closure", "viewpoints", "camera", "safety", "skyview", "report_samples"),
            ops=("viewpoints.closure", "viewpoints.reconstructability", "viewpoints.strips", "safety.shell",
                 "safety.skyview", "evaluation.samples"),
            description="The final views: the safe, sky-checked views plus views added around the patches "
                        "they leave below the H threshold (each through the shell, sight-line, gimbal and "
                        "sky-view tests); tables `views` and `patches` (what stayed open and why). Holes "
                        "are sought on the targets and on the evaluator's samples of the building and "
                        "vegetation faces (by the planner's own segmentation).")
def coverage_closure(context: dg.AssetExecutionContext, sites: SiteStore, sky_view_ratios: pd.DataFrame,
                     photo_targets: pd.DataFrame, proxy_mesh: ArrayBundle, dsm_shell: ArrayBundle,
                     building_polygons: pd.DataFrame, segmented_mesh: ArrayBundle) -> dg.Output[ArrayBundle]:
    # the viewpoint modules (open3d, numba) are imported when the step runs, not with the definitions
    from semplan_ops.evaluation.samples import surface_samples
    from semplan_ops.safety.shell import ShellCollider
    from semplan_ops.evaluation.completeness import closure_lines
    from semplan_ops.viewpoints.closure import close_coverage, mesh_class_samples, prune_after_closure
    from semplan_ops.viewpoints.reconstructability import MeshRaycaster
    from semplan_ops.viewpoints.strip_gaps import cut_strips_at_stops
    from semplan_ops.viewpoints.strips import prune_redundant_strips

    params = sites.params(context)
    mesh = bundle_to_mesh(proxy_mesh)
    heights = {int(b): (float(lo), float(hi)) for b, lo, hi in
               building_heights(building_polygons)[["building_id", "base_z", "top_z"]].itertuples(index=False)}
    raycaster = MeshRaycaster(mesh.vertices, mesh.faces)
    views = sky_view_ratios
    if params.viewpoints.prune_redundant_strips:
        # building strips the other final views make redundant go before the holes are closed (issue 16)
        points, normals, _ = surface_samples(mesh.vertices, mesh.faces, params.closure.samples_per_m2)
        views = prune_redundant_strips(views, points, normals, raycaster, params.viewpoints, params.camera)
    pruned = {k: int(views.attrs.get(k, 0)) for k in ("pruned_strips", "pruned_views")}
    views, patches, summary = close_coverage(
        views, photo_targets, raycaster,
        ShellCollider(bundle_to_shell(dsm_shell)), heights, params.closure, params.viewpoints, params.camera,
        params.safety, params.skyview,
        mesh_class_samples(mesh.vertices, mesh.faces, segmented_mesh["face_labels"], params.report.samples_per_m2,
                           [c for c in PHOTO_CLASSES if params.closure.mesh_target(c) > 0]))
    if params.viewpoints.prune_redundant_strips:
        # the added views make more building strips redundant (the mesh coverage the closure reached holds)
        views = prune_after_closure(views, mesh.vertices, mesh.faces, raycaster, params.viewpoints, params.camera,
                                    params.report.samples_per_m2)
        pruned.update(pruned_after_closure=int(views.attrs.get("pruned_views", 0)))
        summary["pruned_after_closure"] = pruned["pruned_after_closure"]
    # the stops chosen at a sweep's gaps are flown inside it: the sweep is cut there (issue 16)
    views = cut_strips_at_stops(views)
    summary["stops_on_strips"] = int(views.attrs["n_stops_on_strips"])
    summary["strip_cuts"] = int(views.attrs["n_cuts"])
    lines = closure_lines(summary, patches, mesh.origin)
    for line in lines:
        context.log.info(line)
    bundle = ArrayBundle(arrays={}, attrs={"summary": summary, "lines": lines},
                         tables={"views": views, "patches": patches})
    return versioned(bundle, views=len(views), **pruned, views_added=dg.MetadataValue.json(summary["views_added"]),
                     coverage_before=dg.MetadataValue.json(summary["coverage_before"]),
                     coverage_after=dg.MetadataValue.json(summary["coverage_after"]),
                     mesh_coverage_before=dg.MetadataValue.json(summary["mesh_coverage_before"]),
                     mesh_coverage_after=dg.MetadataValue.json(summary["mesh_coverage_after"]),
                     under_target=dg.MetadataValue.json(summary["groups_under_target"]),
                     open_patches=summary["open_patches"], stops_on_strips=summary["stops_on_strips"],
                     strip_cuts=summary["strip_cuts"], seconds=float(summary["seconds"]),
                     patches=table_preview(patches[patches["status"] == "open"], 10))
