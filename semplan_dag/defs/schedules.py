"""Schedules: the nightly re-plan of every site whose inputs changed."""

import dagster as dg

from semplan_dag.planner import observe_site, register_site, replan_selection
from semplan_dag.sites import SiteStore


def build_replan_schedule(cron: str) -> dg.ScheduleDefinition:
    """A schedule that re-plans every site whose inputs or parameters changed since its last plan, and
    nothing else: one run per changed site selecting its stale assets and everything downstream."""

    @dg.schedule(name="nightly_replan", cron_schedule=cron, target=dg.AssetSelection.all(),
                 default_status=dg.DefaultScheduleStatus.RUNNING,
                 description=f"Re-plans changed sites ({cron}; set SEMPLAN_REPLAN_CRON to change).")
    def _replan(context: dg.ScheduleEvaluationContext, sites: SiteStore):
        graph = context.repository_def.asset_graph
        requests = []
        for name, site in sorted(sites.sites(context.instance).items()):
            register_site(context.instance, name)
            observe_site(context.instance, site)
            keys = replan_selection(graph, context.instance, name)
            unpartitioned = [k for k in keys if not graph.get(k).is_partitioned]
            partitioned = [k for k in keys if graph.get(k).is_partitioned]
            if unpartitioned:
                requests.append(dg.RunRequest(run_key=f"model:{context.scheduled_execution_time}",
                                              asset_selection=unpartitioned))
            if partitioned:
                requests.append(dg.RunRequest(run_key=f"{name}:{context.scheduled_execution_time}",
                                              partition_key=name, asset_selection=partitioned,
                                              tags={"semplan/site": name}))
        return requests or dg.SkipReason("no site changed since its last plan")

    return _replan
