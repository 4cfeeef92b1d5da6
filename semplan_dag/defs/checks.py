"""Blocking asset checks on the measured plan (`plan_report`): a failing safety check (clearance, legs,
battery) stops `flight_mission` (which depends on the report) from being written, while the report
itself, which says why, is kept. The coverage check fails with WARN severity (the mission is still
written) unless `[checks] require_coverage = true`. The metadata names the failing views, legs,
sorties, buildings or patches."""

import dagster as dg
import pandas as pd

from semplan_dag.artifacts import ArrayBundle, FileBundle
from semplan_dag.convert import bundle_to_shell
from semplan_dag.defs.common import site_partitions
from semplan_dag.sites import SiteStore
from semplan_ops.route.sorties import shell_violations
from semplan_ops.safety.shell import ShellCollider


@dg.asset_check(asset="plan_report", blocking=True, partitions_def=site_partitions,
                additional_ins={"aco_route": dg.AssetIn(), "dsm_shell": dg.AssetIn(), "energy_graph": dg.AssetIn()},
                description="No viewpoint and no route leg comes within d_safe of the safety shell "
                            "(vertical take-off and landing at home excepted).")
def route_clear_of_shell(context: dg.AssetCheckExecutionContext, sites: SiteStore, plan_report,
                         aco_route: pd.DataFrame, dsm_shell: ArrayBundle, energy_graph: ArrayBundle
                         ) -> dg.AssetCheckResult:
    d_safe = sites.params(context).safety.d_safe
    found = shell_violations(aco_route, energy_graph["home"], ShellCollider(bundle_to_shell(dsm_shell)), d_safe)
    return dg.AssetCheckResult(
        passed=bool(len(found["views_too_close"]) == 0 and len(found["legs_too_close"]) == 0),
        metadata={"min_view_clearance_m": found["min_view_clearance_m"],
                  "views_too_close": [int(v) for v in found["views_too_close"][:20]],
                  "legs_too_close (route order)": [int(o) for o in found["legs_too_close"][:20]],
                  "d_safe_m": d_safe})


@dg.asset_check(asset="plan_report", blocking=True, partitions_def=site_partitions,
                additional_ins={"aco_route": dg.AssetIn()},
                description="Every sortie's energy is within the usable battery.")
def sorties_within_battery(context: dg.AssetCheckExecutionContext, sites: SiteStore, plan_report,
                           aco_route: pd.DataFrame) -> dg.AssetCheckResult:
    usable_j = sites.params(context).route.usable_battery_j
    per_sortie = aco_route.groupby("sortie")["leg_energy_j"].sum()
    over = per_sortie[per_sortie > usable_j * (1 + 1e-9)]
    return dg.AssetCheckResult(
        passed=bool(over.empty),
        metadata={"usable_wh": usable_j / 3600.0,
                  "sortie_wh": {int(k): round(v / 3600.0, 2) for k, v in per_sortie.items()},
                  "over_budget_sorties": [int(k) for k in over.index]})


@dg.asset_check(asset="plan_report", blocking=True, partitions_def=site_partitions,
                description="Building coverage (area share with reconstructability H >= 1.3, measured by "
                            "the evaluator from the final poses, after coverage closure) reaches [report] "
                            "building_coverage_min. A shortfall is a warning (the mission is written and the "
                            "report names the buildings and patches under target) unless [checks] "
                            "require_coverage = true makes it block the mission.")
def building_coverage(context: dg.AssetCheckExecutionContext, sites: SiteStore,
                      plan_report: FileBundle) -> dg.AssetCheckResult:
    params = sites.params(context)
    threshold = params.report.building_coverage_min
    coverage = plan_report.attrs["coverage_by_class"].get("building")
    if coverage is None:
        return dg.AssetCheckResult(passed=True, metadata={"building_coverage": "no building surface"})
    under = plan_report.attrs.get("under_target", [])
    passed = bool(coverage >= threshold and not (params.checks.require_coverage and under))
    severity = dg.AssetCheckSeverity.ERROR if params.checks.require_coverage else dg.AssetCheckSeverity.WARN
    return dg.AssetCheckResult(passed=passed, severity=severity,
                               metadata={"building_coverage": float(coverage), "threshold": threshold,
                                         "require_coverage": params.checks.require_coverage,
                                         "under_target": dg.MetadataValue.json(under[:20])})
