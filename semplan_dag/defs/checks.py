"""Blocking asset checks on the measured plan (`plan_report`): a failing safety check (clearance, legs,
battery) stops `flight_mission` (which depends on the report) from being written, while the report
itself, which says why, is kept. The coverage check fails with WARN severity (the mission is still
written) unless `[checks] require_coverage = true`. The metadata names the failing views, legs,
sorties, buildings or patches.

The four checks run in one step (`plan_report_checks`, a multi-asset check that can run any subset):
one step start, one load of each input, instead of four."""

import dagster as dg
import pandas as pd

from semplan_dag.artifacts import ArrayBundle, FileBundle
from semplan_dag.convert import bundle_to_shell
from semplan_dag.defs.common import site_partitions
from semplan_dag.sites import SiteStore


def _coverage_shortfall(params, plan_report: FileBundle) -> dict | None:
    """Building coverage against [report] building_coverage_min and the buildings / patches under target;
    None when the site has no building surface."""
    coverage = plan_report.attrs["coverage_by_class"].get("building")
    if coverage is None:
        return None
    under = plan_report.attrs.get("under_target", [])
    threshold = params.report.building_coverage_min
    return {"building_coverage": float(coverage), "threshold": threshold, "under_target": under,
            "short": bool(coverage < threshold or under)}


def _coverage_result(name: str, shortfall: dict | None, passed: bool, severity, require: bool) -> dg.AssetCheckResult:
    if shortfall is None:
        return dg.AssetCheckResult(check_name=name, asset_key="plan_report", passed=True,
                                   metadata={"building_coverage": "no building surface"})
    return dg.AssetCheckResult(check_name=name, asset_key="plan_report", passed=passed, severity=severity,
                               metadata={"building_coverage": shortfall["building_coverage"],
                                         "threshold": shortfall["threshold"], "require_coverage": require,
                                         "under_target": dg.MetadataValue.json(shortfall["under_target"][:20])})


#: The checks on plan_report. Two coverage checks, because blocking is a property of the check's
#: definition: the warning is never blocking (so the UI's automation writes the mission after it), the
#: requirement blocks only when asked for.
PLAN_REPORT_CHECKS = [
    dg.AssetCheckSpec("route_clear_of_shell", asset="plan_report", blocking=True, partitions_def=site_partitions,
                      additional_deps=["aco_route", "dsm_shell", "energy_graph"],
                      description="No viewpoint and no route leg comes within d_safe of the safety shell "
                                  "(vertical take-off and landing at home excepted)."),
    dg.AssetCheckSpec("sorties_within_battery", asset="plan_report", blocking=True, partitions_def=site_partitions,
                      additional_deps=["aco_route"],
                      description="Every sortie's energy is within the usable battery."),
    dg.AssetCheckSpec("building_coverage", asset="plan_report", blocking=False, partitions_def=site_partitions,
                      description="Building coverage (area share with reconstructability H >= 1.3, measured by "
                                  "the evaluator from the final poses, after coverage closure) reaches [report] "
                                  "building_coverage_min and no building or patch is under target. A shortfall "
                                  "is a warning: the mission is written and the report names what is under "
                                  "target."),
    dg.AssetCheckSpec("building_coverage_required", asset="plan_report", blocking=True,
                      partitions_def=site_partitions,
                      description="With [checks] require_coverage = true, a building coverage under [report] "
                                  "building_coverage_min or a building / patch under target blocks the "
                                  "mission; passes otherwise."),
]


@dg.multi_asset_check(specs=PLAN_REPORT_CHECKS, can_subset=True,
                      ins={"plan_report": dg.AssetIn(), "aco_route": dg.AssetIn(), "dsm_shell": dg.AssetIn(),
                           "energy_graph": dg.AssetIn()},
                      description="The blocking safety checks and the coverage checks of the measured plan.")
def plan_report_checks(context: dg.AssetCheckExecutionContext, sites: SiteStore, plan_report: FileBundle,
                       aco_route: pd.DataFrame, dsm_shell: ArrayBundle, energy_graph: ArrayBundle):
    params = sites.params(context)
    selected = {key.name for key in context.selected_asset_check_keys}
    if "route_clear_of_shell" in selected:
        yield _route_clear_of_shell(params, aco_route, dsm_shell, energy_graph)
    if "sorties_within_battery" in selected:
        yield _sorties_within_battery(params, aco_route)
    shortfall = _coverage_shortfall(params, plan_report)
    if "building_coverage" in selected:
        passed = shortfall is None or shortfall["building_coverage"] >= shortfall["threshold"]
        yield _coverage_result("building_coverage", shortfall, passed, dg.AssetCheckSeverity.WARN,
                               params.checks.require_coverage)
    if "building_coverage_required" in selected:
        require = params.checks.require_coverage
        passed = shortfall is None or not (require and shortfall["short"])
        yield _coverage_result("building_coverage_required", shortfall, passed, dg.AssetCheckSeverity.ERROR, require)


def _route_clear_of_shell(params, aco_route: pd.DataFrame, dsm_shell: ArrayBundle,
                          energy_graph: ArrayBundle) -> dg.AssetCheckResult:
    from semplan_ops.route.sorties import shell_violations
    from semplan_ops.safety.shell import ShellCollider

    d_safe = params.safety.d_safe
    found = shell_violations(aco_route, energy_graph["home"], ShellCollider(bundle_to_shell(dsm_shell)), d_safe)
    return dg.AssetCheckResult(
        check_name="route_clear_of_shell", asset_key="plan_report",
        passed=bool(len(found["views_too_close"]) == 0 and len(found["legs_too_close"]) == 0),
        metadata={"min_view_clearance_m": found["min_view_clearance_m"],
                  "views_too_close": [int(v) for v in found["views_too_close"][:20]],
                  "legs_too_close (route order)": [int(o) for o in found["legs_too_close"][:20]],
                  "d_safe_m": d_safe})


def _sorties_within_battery(params, aco_route: pd.DataFrame) -> dg.AssetCheckResult:
    usable_j = params.route.usable_battery_j
    per_sortie = aco_route.groupby("sortie")["leg_energy_j"].sum()
    over = per_sortie[per_sortie > usable_j * (1 + 1e-9)]
    return dg.AssetCheckResult(
        check_name="sorties_within_battery", asset_key="plan_report", passed=bool(over.empty),
        metadata={"usable_wh": usable_j / 3600.0,
                  "sortie_wh": {int(k): round(v / 3600.0, 2) for k, v in per_sortie.items()},
                  "over_budget_sorties": [int(k) for k in over.index]})
