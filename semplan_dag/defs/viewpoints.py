"""Multi-resolution viewpoints (§3.4.2): one flight-strip table per class, then the merged set with
submodular point-target views. The viewpoint modules (open3d, numba) are imported by the steps that use
them."""


import dagster as dg
import pandas as pd

from semplan_dag.artifacts import ArrayBundle
from semplan_dag.convert import bundle_to_mesh, bundle_to_shell
from semplan_dag.defs.common import site_asset, versioned
from semplan_dag.sites import SiteStore
from semplan_ops.core.labels import PHOTO_CLASSES

#: Classes whose asset may fly sweeps (which of them do is `[viewpoints] sweep_classes`); they read the DSM.
TERRAIN_CLASSES = ("ground", "vegetation", "water")


def _class_asset(cls: str):
    if cls in TERRAIN_CLASSES:
        # Terrain classes: boustrophedon sweeps over the class's near-horizontal targets, the altitude
        # following the DSM (viewpoints.sweeps); the rest of the class as flight strips.
        @site_asset(name=f"viewpoints_{cls}", group="viewpoints",
                    ops=("viewpoints.sweeps", "viewpoints.strips", "viewpoints.camera"),
                    # a region shared by several swept classes is flown by one of them (viewpoints.sweeps):
                    # every terrain class's own keys decide which, and at what overlap
                    params=("viewpoints", *(f"viewpoints_{c}" for c in TERRAIN_CLASSES), "camera"),
                    description=f"Viewpoints of the {cls} targets: terrain sweeps (one boustrophedon pattern per "
                                "region and altitude band, terrain-following) plus strips on the rest.")
        def _sweep_asset(context: dg.AssetExecutionContext, sites: SiteStore, photo_targets: pd.DataFrame,
                         dsm_shell: ArrayBundle) -> dg.Output[pd.DataFrame]:
            from semplan_ops.viewpoints.sweeps import sweep_viewpoints

            params = sites.params(context)
            table = sweep_viewpoints(photo_targets, cls, bundle_to_shell(dsm_shell), params.viewpoints, params.camera)
            return versioned(table, views=len(table), strips=int(table["strip_id"].nunique()) if len(table) else 0,
                             distance_m=params.viewpoints.class_distance(cls),
                             sweep_regions=int(table.attrs["sweep_regions"]),
                             sweep_strips=int(table.attrs["sweep_strips"]),
                             distance_capture=int((table["capture"] == "distance").sum()))

        return _sweep_asset

    @site_asset(name=f"viewpoints_{cls}", group="viewpoints", ops=("viewpoints.strips", "viewpoints.camera"),
                params=("viewpoints", f"viewpoints_{cls}", "camera", *(("safety",) if cls == "building" else ())),
                description=f"Flight-strip viewpoints on the {cls} surface and line targets.")
    def _asset(context: dg.AssetExecutionContext, sites: SiteStore, photo_targets: pd.DataFrame) -> dg.Output[pd.DataFrame]:
        from semplan_ops.viewpoints.strips import class_viewpoints

        params = sites.params(context)
        table = class_viewpoints(photo_targets, cls, params.viewpoints, params.camera,
                                 params.safety if cls == "building" else None)
        return versioned(table, views=len(table), strips=int(table["strip_id"].nunique()) if len(table) else 0,
                         raised_low_views=int(table.attrs.get("raised_low_views", 0)),
                         distance_m=params.viewpoints.class_distance(cls))

    return _asset


class_assets = [_class_asset(cls) for cls in PHOTO_CLASSES]


@site_asset(group="viewpoints", ops=("viewpoints.strips", "viewpoints.reconstructability", "viewpoints.camera"), params=("viewpoints", "camera"),
            ins={f"viewpoints_{cls}": dg.AssetIn() for cls in PHOTO_CLASSES},
            description="All viewpoints: the class tables merged plus greedy submodular point-target views.")
def viewpoints(context: dg.AssetExecutionContext, sites: SiteStore, photo_targets: pd.DataFrame,
               proxy_mesh: ArrayBundle, **class_tables: pd.DataFrame) -> dg.Output[pd.DataFrame]:
    from semplan_ops.viewpoints.reconstructability import MeshRaycaster
    from semplan_ops.viewpoints.strips import merge_viewpoints

    params = sites.params(context)
    mesh = bundle_to_mesh(proxy_mesh)
    tables = {name.removeprefix("viewpoints_"): t for name, t in class_tables.items()}
    table, summary = merge_viewpoints(tables, photo_targets, MeshRaycaster(mesh.vertices, mesh.faces),
                                      params.viewpoints, params.camera)
    return versioned(table, views=len(table), **_flat(summary))


def _flat(summary: dict, prefix: str = "") -> dict:
    out = {}
    for key, value in summary.items():
        if isinstance(value, dict):
            out.update(_flat(value, f"{prefix}{key}_"))
        elif isinstance(value, (int, float, str, bool)):
            out[f"{prefix}{key}"] = value
    return out
