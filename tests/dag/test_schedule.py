"""The nightly re-plan schedule: with 3 planned sites, changing one site's [route] section makes the
tick request exactly one run, for that site, selecting only the route-and-after assets; running it
materialises exactly those."""

import datetime

import dagster as dg
import pytest

from semplan_dag.definitions import build_definitions
from semplan_dag.planner import plan_site
from semplan_dag.sites import discover_sites

pytestmark = pytest.mark.slow


def _tick(defs, instance):
    schedule = defs.resolve_schedule_def("nightly_replan")
    with dg.build_schedule_context(instance=instance, repository_def=defs.get_repository_def(),
                                   scheduled_execution_time=datetime.datetime.now(datetime.timezone.utc),
                                   resources={"sites": defs.resources["sites"]}) as context:
        return schedule.evaluate_tick(context)


def test_schedule_requests_one_run_for_the_changed_site(tmp_path, isolated_state, small_site_params, make_site,
                                                        set_key, test_model, route_and_after):
    instance, _ = isolated_state
    sites_dir = tmp_path / "sites"
    for i, name in enumerate(("north", "south", "west")):
        make_site(sites_dir, name, 41 + i, small_site_params)
    defs = build_definitions(str(sites_dir), str(tmp_path / "artifacts"), model=test_model)
    sites = discover_sites(sites_dir)
    for site in sites.values():
        run = plan_site(defs, instance, site)
        assert run.success, (site.name, run.error)

    quiet = _tick(defs, instance)
    assert not quiet.run_requests and quiet.skip_message

    set_key(sites_dir / "south" / "site.toml", "route", "speed_m_s", "6.5")
    tick = _tick(defs, instance)
    assert len(tick.run_requests) == 1
    request = tick.run_requests[0]
    assert request.partition_key == "south"
    selected = {k.to_user_string() for k in request.asset_selection}
    assert "energy_graph" in selected and selected <= route_and_after

    job = defs.resolve_implicit_global_asset_job_def().get_subset(asset_selection=set(request.asset_selection))
    result = job.execute_in_process(instance=instance, partition_key="south", raise_on_error=False)
    assert result.success
    done = {e.asset_key.to_user_string() for e in result.all_events if e.event_type_value == "ASSET_MATERIALIZATION"}
    assert done == selected
