"""Sensors: the site sensor (partitions + source observations) and the automation sensor."""

import json

import dagster as dg

from semplan_dag.defs.common import site_partitions
from semplan_dag.planner import observation_events
from semplan_dag.sites import SiteStore, site_versions


@dg.sensor(default_status=dg.DefaultSensorStatus.RUNNING, minimum_interval_seconds=30,
           description="Adds a `site` partition for each site folder holding a mesh and records a new data "
                       "version for every changed mesh file or site.toml section; the automation sensor "
                       "then re-plans what those changes make stale.")
def site_sensor(context: dg.SensorEvaluationContext, sites: SiteStore) -> dg.SensorResult:
    found = sites.sites(context.instance)
    known = set(context.instance.get_dynamic_partitions(site_partitions.name))
    new = sorted(set(found) - known)
    cursor = json.loads(context.cursor) if context.cursor else {}
    events: list[dg.AssetObservation] = []
    for name, site in found.items():
        versions = site_versions(site)
        events += observation_events(site, versions, cursor.get(name, {}))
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
