"""Flight safety (§3.5): the DSM safety shell, collision-adjusted viewpoints, the RTK sky-view check.
The safety modules (open3d) are imported by the steps that use them."""


import dagster as dg
import numpy as np
import pandas as pd

from semplan_dag.artifacts import ArrayBundle
from semplan_dag.convert import building_heights, bundle_to_mesh, bundle_to_shell, shell_to_bundle
from semplan_dag.defs.common import SIDE_LANE, site_asset, versioned
from semplan_dag.sites import SiteStore


@site_asset(group="safety", params=("safety",), ops=("safety.shell",), tags=SIDE_LANE,
            description="Gridded DSM safety shell: top elevation of the proxy per cell (§3.5.1).")
def dsm_shell(context: dg.AssetExecutionContext, sites: SiteStore, proxy_mesh: ArrayBundle) -> dg.Output[ArrayBundle]:
    from semplan_ops.safety.shell import build_dsm_shell

    mesh = bundle_to_mesh(proxy_mesh)
    shell = build_dsm_shell(mesh.vertices, mesh.faces, sites.params(context).safety.cell_size_m)
    return versioned(shell_to_bundle(shell), rows=int(shell.shape[0]), columns=int(shell.shape[1]),
                     cell_size_m=float(shell.cell_size), top_m=float(shell.elevation.max()),
                     base_m=float(shell.base_z))


@site_asset(group="safety", params=("safety",), ops=("safety.shell", "viewpoints.camera"),
            description="Viewpoints checked against the shell with a 2 d_safe box and the line of sight; "
                        "colliding ones rotated upwards about their sample, or dropped.")
def safe_viewpoints(context: dg.AssetExecutionContext, sites: SiteStore, viewpoints: pd.DataFrame,
                    dsm_shell: ArrayBundle) -> dg.Output[pd.DataFrame]:
    from semplan_ops.safety.shell import ShellCollider, adjust_viewpoints

    safety = sites.params(context).safety
    collider = ShellCollider(bundle_to_shell(dsm_shell))
    table = adjust_viewpoints(viewpoints, collider, safety)
    counts = table["safety_status"].value_counts().to_dict()
    kept = table[table["safety_status"] != "dropped"]
    clearance = collider.clearance(kept[["x", "y", "z"]].to_numpy()) if len(kept) else np.array([np.inf])
    return versioned(table, **{f"views_{k}": int(v) for k, v in counts.items()},
                     min_clearance_to_shell_m=float(clearance.min()),
                     reasons=dg.MetadataValue.json(table["safety_reason"].value_counts().to_dict()),
                     by_class=dg.MetadataValue.json(
                         {c: {k: int(v) for k, v in g["safety_status"].value_counts().items()}
                          for c, g in table.groupby("class")}))


@site_asset(group="safety", params=("skyview", "safety"), ops=("safety.skyview", "safety.shell"),
            description="Sky-view ratio (upward equidistant fisheye) of low building views; views below 0.5 "
                        "raised in 2 m steps, re-checked against the shell (§3.5.2). The final viewpoint set.")
def sky_view_ratios(context: dg.AssetExecutionContext, sites: SiteStore, safe_viewpoints: pd.DataFrame,
                    proxy_mesh: ArrayBundle, dsm_shell: ArrayBundle,
                    building_polygons: pd.DataFrame) -> dg.Output[pd.DataFrame]:
    from semplan_ops.safety.shell import ShellCollider
    from semplan_ops.safety.skyview import HeightBound, raise_low_views
    from semplan_ops.viewpoints.reconstructability import MeshRaycaster

    params = sites.params(context)
    mesh = bundle_to_mesh(proxy_mesh)
    views = safe_viewpoints[safe_viewpoints["safety_status"] != "dropped"].reset_index(drop=True)
    table = raise_low_views(views, building_heights(building_polygons), MeshRaycaster(mesh.vertices, mesh.faces),
                            ShellCollider(bundle_to_shell(dsm_shell)), params.skyview, params.safety,
                            HeightBound.from_mesh(mesh.vertices, mesh.faces))
    checked = table[np.isfinite(table["sky_ratio_before"])]
    hist, edges = np.histogram(checked["sky_ratio_after"], bins=10, range=(0, 1))
    return versioned(table, views=len(table), checked=len(checked),
                     raised=int((table["raise_m"] > 0).sum()),
                     sky_status=dg.MetadataValue.json(table["sky_status"].value_counts().to_dict()),
                     sky_ratio_histogram=dg.MetadataValue.json({f"{a:.1f}-{b:.1f}": int(h) for a, b, h in
                                                                zip(edges[:-1], edges[1:], hist)}))
