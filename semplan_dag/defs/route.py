"""Low-energy route (§3.6): the collapsed energy graph with safe detours, the ACO tour, battery sorties.
The route modules (numba) are imported by the steps that use them."""


import dagster as dg
import numpy as np
import pandas as pd

from semplan_dag.artifacts import ArrayBundle
from semplan_dag.convert import bundle_to_mesh, bundle_to_shell
from semplan_dag.defs.common import site_asset, versioned
from semplan_dag.sites import SiteStore


@site_asset(group="route", params=("route", "safety", "site", "camera", "mission_settle"), ops=("route.energy",),
            description="Complete energy graph over the final viewpoints: strips collapsed to forced edges, "
                        "blocked legs replaced by their cheapest safe detour.")
def energy_graph(context: dg.AssetExecutionContext, sites: SiteStore, coverage_closure: ArrayBundle,
                 dsm_shell: ArrayBundle, proxy_mesh: ArrayBundle, segmented_mesh: ArrayBundle) -> dg.Output[ArrayBundle]:
    from semplan_ops.route.energy import EnergyModel, build_energy_graph, check_home
    from semplan_ops.route.sorties import home_point
    from semplan_ops.safety.shell import ShellCollider

    params = sites.params(context)
    mesh = bundle_to_mesh(proxy_mesh)
    collider = ShellCollider(bundle_to_shell(dsm_shell))
    home = check_home(home_point(mesh.vertices, mesh.faces, segmented_mesh["face_labels"], collider.shell,
                                 params.site.takeoff, mesh.origin), collider)
    model = EnergyModel.from_params(params.route, params.mission)
    graph = build_energy_graph(coverage_closure.tables["views"], collider, params.safety.d_safe, model, home, params.camera,
                               neighbours=params.route.graph_neighbours,
                               dense_max_nodes=params.route.dense_graph_max_nodes)
    finite = np.isfinite(graph.leg_cost if graph.is_sparse else graph.cost)
    return versioned(ArrayBundle(arrays=graph.to_arrays()), nodes=int(graph.n_nodes), photos=int(graph.n_photos),
                     photos_on_move=int(graph.view_on_move.sum()), photo_stops=int(graph.n_stops),
                     strips=len(graph.strip_ids), detoured_legs=int(graph.n_detours), legs=int(graph.n_legs),
                     sparse=bool(graph.is_sparse),
                     detours_around=int(graph.detour_around.sum()),
                     unreachable_legs=int((~finite).sum()), home=[float(v) for v in home])


@site_asset(group="route", params=("route",), ops=("route.aco", "route.sorties", "route.energy"),
            description="The route: ACO (or LKH) tour over the energy graph, split into battery sorties.")
def aco_route(context: dg.AssetExecutionContext, sites: SiteStore, energy_graph: ArrayBundle) -> dg.Output[pd.DataFrame]:
    from semplan_ops.route.aco import solve_route
    from semplan_ops.route.energy import EnergyGraph, EnergyModel
    from semplan_ops.route.sorties import plan_sorties, route_summary, route_table

    params = sites.params(context).route
    graph = EnergyGraph.from_arrays(energy_graph.arrays)
    model = EnergyModel.from_params(params)
    tour = solve_route(graph, params)
    sorties = plan_sorties(graph, tour, params)
    table = route_table(graph, sorties, model)
    summary = route_summary(table, graph.home, model)
    per_sortie = table.groupby("sortie").agg(rows=("order", "size"), photos=("view_id", lambda v: int((v >= 0).sum())),
                                             energy_wh=("leg_energy_j", lambda e: float(e.sum()) / 3600.0))
    per_sortie["battery_pct"] = 100.0 * per_sortie["energy_wh"] / params.battery_wh
    per_sortie["usable_battery_pct"] = 100.0 * per_sortie["energy_wh"] * 3600.0 / params.usable_battery_j
    return versioned(table, solver=tour.solver, solver_seconds=float(tour.seconds), iterations=int(tour.iterations),
                     tour_energy_wh=float(tour.energy_j / 3600.0),
                     per_sortie=dg.MetadataValue.md(per_sortie.round(2).reset_index().to_markdown(index=False)),
                     **{k: v for k, v in summary.items() if isinstance(v, (int, float))})
