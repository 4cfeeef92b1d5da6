"""Sensors and schedules: the site sensor (partitions + source observations) and the automation sensor."""


import json

import dagster as dg
from dagster._core.definitions.data_version import DATA_VERSION_TAG

from semplan_dag.defs.common import site_partitions
from semplan_dag.sites import SiteStore, site_versions


def observation_events(site: str, versions: dict[str, str], previous: dict[str, str]) -> list[dg.AssetObservation]:
    """Observations of the source assets of one site whose data version changed."""
    return [
        dg.AssetObservation(asset_key=key, partition=site, tags={DATA_VERSION_TAG: version})
        for key, version in versions.items()
        if previous.get(key) != version
    ]


@dg.sensor(default_status=dg.DefaultSensorStatus.RUNNING, minimum_interval_seconds=30,
           description="Adds a `site` partition for each site folder holding a mesh and records a new data "
                       "version for every changed mesh file or site.toml section; the automation sensor "
                       "then re-plans what those changes make stale.")
def site_sensor(context: dg.SensorEvaluationContext, sites: SiteStore) -> dg.SensorResult:
    found = sites.sites()
    known = set(context.instance.get_dynamic_partitions(site_partitions.name))
    new = sorted(set(found) - known)
    cursor = json.loads(context.cursor) if context.cursor else {}
    events: list[dg.AssetObservation] = []
    for name, site in found.items():
        versions = site_versions(site)
        events += observation_events(name, versions, cursor.get(name, {}))
        cursor[name] = versions
    requests = [site_partitions.build_add_request(new)] if new else []
    return dg.SensorResult(dynamic_partitions_requests=requests, asset_events=events,
                           cursor=json.dumps(cursor, sort_keys=True))


automation_sensor = dg.AutomationConditionSensorDefinition(
    "semplan_automation",
    target=dg.AssetSelection.all(),
    default_status=dg.DefaultSensorStatus.RUNNING,
    minimum_interval_seconds=30,
    description="Evaluates every asset's eager automation condition, so changed inputs re-plan by themselves.",
)


def build_replan_schedule(cron: str) -> dg.ScheduleDefinition:
    """A schedule that re-plans every site whose inputs or parameters changed since its last plan, and
    nothing else: one run per changed site selecting its stale assets and everything downstream."""
    from semplan_dag.planner import observe_site, register_site, replan_selection

    @dg.schedule(name="nightly_replan", cron_schedule=cron, target=dg.AssetSelection.all(),
                 default_status=dg.DefaultScheduleStatus.RUNNING,
                 description=f"Re-plans changed sites ({cron}; set SEMPLAN_REPLAN_CRON to change).")
    def _replan(context: dg.ScheduleEvaluationContext, sites: SiteStore):
        graph = context.repository_def.asset_graph
        requests = []
        for name, site in sorted(sites.sites().items()):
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
