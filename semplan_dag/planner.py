"""In-process planning of one site, as the CLI and the tests run it.

The same steps the automation sensor takes in a deployment: register the site partition, observe its
source assets (mesh hash, parameter-section hashes), resolve which assets of that partition are stale
or missing from Dagster's own data-version provenance, and materialize only those.
"""

from __future__ import annotations

import os
import socket
import threading
import time
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import dagster as dg
from dagster._core.asset_graph_view.asset_graph_view import AssetGraphView
from dagster._core.definitions.data_version import CachingStaleStatusResolver, StaleStatus, DATA_VERSION_TAG
from dagster._core.definitions.temporal_context import TemporalContext
from dagster._core.events import DagsterEventType
from dagster._time import get_current_datetime

from semplan_dag.defs.automation import observation_events
from semplan_dag.defs.common import site_partitions
from semplan_dag.sites import SiteInputs, site_versions

QUIET = {"loggers": {"console": {"config": {"log_level": "CRITICAL"}}}}


@dataclass
class PlanRun:
    """What one planning pass did for a site."""

    site: str
    observed: list[str] = field(default_factory=list)
    planned: list[str] = field(default_factory=list)
    stage_seconds: dict[str, float] = field(default_factory=dict)
    success: bool = True
    error: str = ""


class PlanError(RuntimeError):
    """A stage failed; the message is the underlying error's."""


def _resolver(instance: dg.DagsterInstance, asset_graph) -> CachingStaleStatusResolver:
    view = AssetGraphView(
        temporal_context=TemporalContext(effective_dt=get_current_datetime(), last_event_id=None),
        instance=instance, asset_graph=asset_graph)
    return CachingStaleStatusResolver(instance=instance, asset_graph=asset_graph, loading_context=view)


def register_site(instance: dg.DagsterInstance, site: str) -> None:
    if not instance.has_dynamic_partition(site_partitions.name, site):
        instance.add_dynamic_partitions(site_partitions.name, [site])


def observe_site(instance: dg.DagsterInstance, site: SiteInputs) -> list[str]:
    """Record new data versions of the site's source assets; returns the sources that changed."""
    previous = {}
    for key in site_versions(site):
        record = instance.get_latest_data_version_record(dg.AssetKey(key), is_source=True, partition_key=site.name)
        if record is not None and record.asset_observation is not None:
            previous[key] = record.asset_observation.tags.get(DATA_VERSION_TAG)
    events = observation_events(site.name, site_versions(site), previous)
    for event in events:
        instance.report_runless_asset_event(event)
    return [e.asset_key.to_user_string() for e in events]


def stale_or_missing(graph, instance: dg.DagsterInstance, site: str,
                     until: Sequence[str] | None = None) -> dict[dg.AssetKey, StaleStatus]:
    """Materializable assets of the partition (and unpartitioned ones) of an asset graph that are stale
    or missing, in topological order, with their status; with `until`, only those and their ancestors."""
    resolver = _resolver(instance, graph)
    scope = None
    if until:
        targets = {dg.AssetKey(k) for k in until}
        scope = targets | {a for t in targets for a in graph.get_ancestor_asset_keys(t)}
    found: dict[dg.AssetKey, StaleStatus] = {}
    for level in graph.toposorted_asset_keys_by_level:
        for key in sorted(level):
            node = graph.get(key)
            if not node.is_materializable or (scope is not None and key not in scope):
                continue
            status = resolver.get_status(key, site if node.is_partitioned else None)
            if status in (StaleStatus.STALE, StaleStatus.MISSING):
                found[key] = status
    return found


def next_wave(graph, pending: dict[dg.AssetKey, StaleStatus]) -> list[dg.AssetKey]:
    """The pending assets that can run now without wasting work.

    A stale asset whose ancestor is also pending waits: once the ancestor has run, its new data
    version decides whether the asset is still stale (identical output leaves it fresh). Everything
    else runs, in one run, in topological order.
    """
    waiting = {k for k, status in pending.items() if status == StaleStatus.STALE
               and graph.get_ancestor_asset_keys(k) & pending.keys()}
    return [k for k in pending if k not in waiting and not graph.get_ancestor_asset_keys(k) & waiting]


def replan_selection(graph, instance: dg.DagsterInstance, site: str) -> list[dg.AssetKey]:
    """Everything one run must materialise to bring a site up to date: the stale or missing assets and
    all their descendants, in topological order."""
    selected = set(stale_or_missing(graph, instance, site))
    frontier = list(selected)
    while frontier:
        for child in graph.get(frontier.pop()).child_keys:
            if child not in selected:
                selected.add(child)
                frontier.append(child)
    order = [k for level in graph.toposorted_asset_keys_by_level for k in sorted(level)]
    return [k for k in order if k in selected and graph.get(k).is_materializable]


def fail_orphaned_runs(instance: dg.DagsterInstance) -> list[str]:
    """Mark runs started by a `semplan plan` process on this host that no longer exists as failed (a
    killed plan would otherwise stay STARTED and hold automation back). Returns their run ids."""
    from dagster._core.storage.dagster_run import DagsterRunStatus

    failed = []
    for record in instance.get_runs(filters=dg.RunsFilter(statuses=[DagsterRunStatus.STARTED],
                                                          tags={"semplan/host": socket.gethostname()})):
        pid = int(record.tags.get("semplan/pid", "0"))
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            instance.report_run_failed(record, message=f"the semplan plan process {pid} is gone")
            failed.append(record.run_id)
        except PermissionError:
            pass
    return failed


def plan_site(defs: dg.Definitions, instance: dg.DagsterInstance, site: SiteInputs,
              progress: Callable[[str, float, str], None] | None = None,
              until: Sequence[str] | None = None) -> PlanRun:
    """Register, observe, and materialize what is stale or missing for one site (up to `until`),
    in waves so that an asset re-run with identical output leaves its children fresh."""
    run = PlanRun(site=site.name)
    fail_orphaned_runs(instance)
    register_site(instance, site.name)
    run.observed = observe_site(instance, site)
    graph = defs.resolve_asset_graph()
    while run.success:
        pending = stale_or_missing(graph, instance, site.name, until)
        pending = {k: v for k, v in pending.items() if k.to_user_string() not in run.planned}
        wave = next_wave(graph, pending)
        if not wave:
            break
        run.planned += [k.to_user_string() for k in wave]
        for partitioned in (False, True):
            batch = [k for k in wave if graph.get(k).is_partitioned == partitioned]
            if batch and run.success:
                _materialize(defs, instance, batch, site.name if partitioned else None, run, progress)
    return run


def guarding_checks(graph, keys: Sequence[dg.AssetKey]) -> set:
    """Checks to run with `keys`: their own, plus the blocking checks of parents that are not re-run,
    so a mission is never written past a failed check because only the mission was missing."""
    selected = set(keys)
    checks = {c for k in selected for c in graph.get(k).check_keys}
    for key in selected:
        for parent in graph.get(key).parent_keys - selected:
            if graph.has(parent):
                checks |= {c for c in graph.get(parent).check_keys if graph.get_check_spec(c).blocking}
    return checks


def _materialize(defs, instance, keys, partition, run: PlanRun, progress) -> None:
    graph = defs.resolve_asset_graph()
    job = defs.resolve_implicit_global_asset_job_def().get_subset(
        asset_selection=set(keys), asset_check_selection=guarding_checks(graph, keys))
    tag = uuid.uuid4().hex
    stop = threading.Event()
    watcher = threading.Thread(target=_watch, args=(instance, tag, run, progress, stop), daemon=True)
    watcher.start()
    try:
        result = job.execute_in_process(instance=instance, partition_key=partition, run_config=QUIET,
                                        tags={"semplan/plan": tag, "semplan/pid": str(os.getpid()),
                                              "semplan/host": socket.gethostname()}, raise_on_error=False)
    finally:
        stop.set()
        watcher.join()
    _report_missed_steps(result, run, progress)
    if not result.success:
        run.success = False
        run.error = _failure_message(result)


def _watch(instance, tag, run: PlanRun, progress, stop: threading.Event) -> None:
    """Report each finished step as it lands in the event log (one line per stage)."""
    n_seen = 0
    started: dict[str, float] = {}
    run_id = None
    while True:
        done = stop.is_set()
        if run_id is None:
            runs = instance.get_runs(filters=dg.RunsFilter(tags={"semplan/plan": tag}), limit=1)
            run_id = runs[0].run_id if runs else None
        if run_id is not None:
            records = instance.all_logs(run_id)
            new, n_seen = records[n_seen:], len(records)
            for record in new:
                ev = record.dagster_event
                if ev is None:
                    continue
                step = ev.step_key
                if ev.event_type == DagsterEventType.STEP_START:
                    started[step] = record.timestamp
                elif ev.event_type in (DagsterEventType.STEP_SUCCESS, DagsterEventType.STEP_FAILURE):
                    seconds = record.timestamp - started.get(step, record.timestamp)
                    ok = ev.event_type == DagsterEventType.STEP_SUCCESS
                    run.stage_seconds[step] = seconds
                    if progress:
                        progress(step, seconds, "ok" if ok else "FAILED")
        if done:
            return
        time.sleep(0.2)


def _report_missed_steps(result, run: PlanRun, progress) -> None:
    """Report, from the run's own events, any finished step the event-log watcher did not see."""
    for event in result.all_events:
        step = event.step_key
        if event.event_type in (DagsterEventType.STEP_SUCCESS, DagsterEventType.STEP_FAILURE) \
                and step not in run.stage_seconds:
            ok = event.event_type == DagsterEventType.STEP_SUCCESS
            seconds = event.event_specific_data.duration_ms / 1000.0 if ok else 0.0
            run.stage_seconds[step] = seconds
            if progress:
                progress(step, seconds, "ok" if ok else "FAILED")


def _failed_checks(result) -> list[str]:
    """One line per failed blocking check of a run: its name and its metadata (what failed, by how much)."""
    lines = []
    for event in result.all_events:
        if event.event_type == DagsterEventType.ASSET_CHECK_EVALUATION:
            evaluation = event.event_specific_data
            if not evaluation.passed and evaluation.blocking:
                facts = ", ".join(f"{k} {getattr(v, 'value', v)}" for k, v in evaluation.metadata.items())
                lines.append(f"check {evaluation.check_name} on {evaluation.asset_key.to_user_string()} failed "
                             f"({facts}); the mission files were not written")
    return lines


def _failure_message(result) -> str:
    checks = _failed_checks(result)
    if checks:
        return "; ".join(checks)
    for event in result.all_events:
        if event.event_type == DagsterEventType.STEP_FAILURE:
            error = event.step_failure_data.error
            while error is not None and error.cause is not None and error.cls_name in (
                    "DagsterExecutionStepExecutionError", "DagsterUserCodeExecutionError"):
                error = error.cause
            if error is not None:
                return f"{event.step_key}: {error.message.strip()}"
    return "planning failed"
