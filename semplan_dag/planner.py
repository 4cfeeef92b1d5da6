"""In-process planning of one site, as the CLI and the tests run it.

The same steps the automation sensor takes in a deployment: register the site partition, observe its
source assets (mesh hash, parameter-section hashes), resolve which assets of that partition are stale
or missing from Dagster's own data-version provenance, and materialize only those.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import itertools
import json
import os
import socket
import subprocess
import threading
import uuid
from collections.abc import Callable, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field

import dagster as dg
from dagster._core.asset_graph_view.asset_graph_view import AssetGraphView
from dagster._core.definitions.data_version import CachingStaleStatusResolver, StaleStatus, DATA_VERSION_TAG
from dagster._core.definitions.temporal_context import TemporalContext
from dagster._core.events import DagsterEventType
from dagster._time import get_current_datetime

from semplan_dag.defs.common import LANE_TAG, site_partitions
from semplan_dag.sites import SITE_MESH, SiteInputs, recorded_paths, site_versions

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
    #: asset checks evaluated during this pass
    checked: set = field(default_factory=set)


def _resolver(instance: dg.DagsterInstance, asset_graph) -> CachingStaleStatusResolver:
    view = AssetGraphView(
        temporal_context=TemporalContext(effective_dt=get_current_datetime(), last_event_id=None),
        instance=instance, asset_graph=asset_graph)
    return CachingStaleStatusResolver(instance=instance, asset_graph=asset_graph, loading_context=view)


def observation_events(site: SiteInputs, versions: dict[str, str], previous: dict[str, str],
                       recorded: dict[str, str] | None = None) -> list[dg.AssetObservation]:
    """Observations of the source assets of one site whose data version changed. Every `site_mesh`
    observation records the site's mesh and parameter paths (the registry of the site); it is also
    made when the version is the same but `recorded` (the paths last recorded) differ."""
    events = []
    for key, version in versions.items():
        moved = key == SITE_MESH and recorded is not None and recorded != site.paths()
        if previous.get(key) != version or moved:
            metadata = site.paths() if key == SITE_MESH else None
            events.append(dg.AssetObservation(asset_key=key, partition=site.name, metadata=metadata,
                                              tags={DATA_VERSION_TAG: version}))
    return events


def register_site(instance: dg.DagsterInstance, site: str) -> None:
    if not instance.has_dynamic_partition(site_partitions.name, site):
        instance.add_dynamic_partitions(site_partitions.name, [site])


def observe_site(instance: dg.DagsterInstance, site: SiteInputs) -> list[str]:
    """Record new data versions of the site's source assets (and where its files are); returns the
    sources that changed."""
    previous = {}
    versions = site_versions(site)
    for key in versions:
        record = instance.get_latest_data_version_record(dg.AssetKey(key), is_source=True, partition_key=site.name)
        if record is not None and record.asset_observation is not None:
            previous[key] = record.asset_observation.tags.get(DATA_VERSION_TAG)
    events = observation_events(site, versions, previous, recorded_paths(instance, site.name))
    for event in events:
        instance.report_runless_asset_event(event)
    return [e.asset_key.to_user_string() for e in events]


@dataclass(frozen=True)
class Pending:
    """Why an asset partition needs to run: `status` (STALE or MISSING) and, for a stale one, the parents
    whose newer data version makes it stale (`parents`) and whether anything else does (`own`: a changed
    source or parameter section, code version, a parent that is not itself pending)."""

    status: StaleStatus
    parents: frozenset = frozenset()
    own: bool = True


def stale_or_missing(graph, instance: dg.DagsterInstance, site: str, until: Sequence[str] | None = None,
                     keys=None) -> dict[dg.AssetKey, Pending]:
    """Materializable assets of the partition (and unpartitioned ones) of an asset graph that are stale
    or missing, in topological order, with why; with `until`, only those and their ancestors; with
    `keys`, only those keys are resolved."""
    resolver = _resolver(instance, graph)
    scope = None
    if until:
        targets = {dg.AssetKey(k) for k in until}
        scope = targets | {a for t in targets for a in graph.get_ancestor_asset_keys(t)}
    found: dict[dg.AssetKey, Pending] = {}
    for level in graph.toposorted_asset_keys_by_level:
        for key in sorted(level):
            node = graph.get(key)
            if not node.is_materializable or (scope is not None and key not in scope) \
                    or (keys is not None and key not in keys):
                continue
            partition = site if node.is_partitioned else None
            status = resolver.get_status(key, partition)
            if status == StaleStatus.MISSING:
                found[key] = Pending(status)
            elif status == StaleStatus.STALE:
                causes = resolver.get_stale_causes(key, partition)
                parents = frozenset(c.dependency.asset_key for c in causes if c.dependency is not None
                                    and graph.has(c.dependency.asset_key)
                                    and graph.get(c.dependency.asset_key).is_materializable)
                own = any(c.dependency is None or c.dependency.asset_key not in parents for c in causes)
                found[key] = Pending(status, parents, own)
    return found


def next_wave(graph, pending: dict[dg.AssetKey, Pending]) -> list[dg.AssetKey]:
    """The pending assets that can run now without wasting work, in one run, in topological order.

    A stale asset that is stale only because pending parents will change waits: once they have run,
    their new data versions decide whether it is still stale (identical output leaves it fresh). One
    stale for a reason of its own (its parameters, code, a parent already re-run) runs now, together
    with its pending ancestors; so does a missing one. Whatever depends on a waiting asset waits too, and
    so does an asset reached from a running ancestor through one that is not running.
    """
    waiting = {k for k, p in pending.items()
               if p.status == StaleStatus.STALE and not p.own and p.parents & pending.keys()}
    ready = [k for k in pending if k not in waiting and not graph.get_ancestor_asset_keys(k) & waiting]
    # an asset runs with an ancestor only when every asset between them runs too: a fresh asset between
    # them (safe_viewpoints between viewpoints and sky_view_ratios) turns stale once the ancestor re-runs
    wave: list[dg.AssetKey] = []
    for key in ready:
        ancestors = graph.get_ancestor_asset_keys(key)
        if descendants(graph, ancestors & set(wave)) & ancestors <= set(wave):
            wave.append(key)
    return wave


def descendants(graph, keys) -> set[dg.AssetKey]:
    """Every asset downstream of `keys` (not the keys themselves, unless one is downstream of another)."""
    found: set[dg.AssetKey] = set()
    frontier = list(keys)
    while frontier:
        for child in graph.get(frontier.pop()).child_keys:
            if child not in found:
                found.add(child)
                frontier.append(child)
    return found


def replan_selection(graph, instance: dg.DagsterInstance, site: str) -> list[dg.AssetKey]:
    """Everything one run must materialise to bring a site up to date: the stale or missing assets and
    all their descendants, in topological order."""
    pending = set(stale_or_missing(graph, instance, site))
    selected = pending | descendants(graph, pending)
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


class StepClock:
    """Pairs the STEP_START and STEP_SUCCESS / STEP_FAILURE events of a run's steps, fed in order.
    `feed(record)` -> (step_key, start, end, succeeded) with start / end timestamps in s when the record
    ends a step, else None."""

    def __init__(self) -> None:
        self.started: dict[str, float] = {}

    def feed(self, record) -> tuple[str, float, float, bool] | None:
        ev = record.dagster_event
        if ev is None:
            return None
        if ev.event_type == DagsterEventType.STEP_START:
            self.started[ev.step_key] = record.timestamp
        elif ev.event_type in (DagsterEventType.STEP_SUCCESS, DagsterEventType.STEP_FAILURE):
            return (ev.step_key, self.started.get(ev.step_key, record.timestamp), record.timestamp,
                    ev.event_type == DagsterEventType.STEP_SUCCESS)
        return None


def plan_site(defs: dg.Definitions, instance: dg.DagsterInstance, site: SiteInputs,
              progress: Callable[[str, float, str], None] | None = None,
              until: Sequence[str] | None = None, changed: set[str] | None = None,
              lane_command: Sequence[str] | None = None) -> PlanRun:
    """Register, observe, and materialize what is stale or missing for one site (up to `until`),
    in waves so that an asset re-run with identical output leaves its children fresh. `changed`: the
    source assets changed since the site was last fully planned, when known (`uptodate.changed_sources`):
    only their descendants can be stale or missing, so only those are resolved. `lane_command`: a
    command that runs a lane of a wave (`run_lane`) in a second process, so the report's references run
    beside the plan (`lane_schedule`); None runs every wave in this process, in order."""
    run = PlanRun(site=site.name)
    fail_orphaned_runs(instance)
    register_site(instance, site.name)
    run.observed = observe_site(instance, site)
    graph = defs.resolve_asset_graph()
    candidates = None if changed is None else descendants(graph, {dg.AssetKey(k) for k in changed})
    pending = stale_or_missing(graph, instance, site.name, until, keys=candidates)
    while run.success:
        wave = next_wave(graph, pending)
        if not wave:
            break
        run.planned += [k.to_user_string() for k in wave]
        for partitioned in (False, True):
            batch = [k for k in wave if graph.get(k).is_partitioned == partitioned]
            if not batch or not run.success:
                continue
            partition = site.name if partitioned else None
            if partitioned and lane_command:
                _materialize_in_lanes(defs, instance, graph, batch, partition, run, progress, lane_command)
            else:
                _materialize_batch(defs, instance, graph, batch, partition, run, progress)
        # only what was waiting and what depends on this wave can have changed status
        rest = (pending.keys() - set(wave)) | descendants(graph, wave)
        done = {dg.AssetKey.from_user_string(k) for k in run.planned}
        pending = {k: v for k, v in stale_or_missing(graph, instance, site.name, until, keys=rest - done).items()}
    return run


def _materialize_batch(defs, instance, graph, keys, partition, run: PlanRun, progress) -> None:
    # a check already evaluated in this pass (and passed, or the pass would have stopped) is not run
    # again for a later batch: each check runs, and prints, once per plan
    checks = guarding_checks(graph, keys, instance, partition) - run.checked
    _materialize(defs, instance, keys, partition, run, progress, checks)


def lane_schedule(graph, batch: Sequence[dg.AssetKey]) -> list[tuple[str, list | int]]:
    """How a batch (topological order) runs in two processes: the assets tagged LANE_TAG in a side lane,
    the rest here, each in its own order. -> actions for this process, in order: ("run", keys) materializes
    keys here; ("send", keys) hands the lane its next request; ("wait", n) waits until the lane has done its
    first n requests. A request is sent as soon as what it needs from this process is stored (a run here
    ends early for it), and this process waits only before an asset that needs the lane's result. Of the
    lane assets that can be sent together, those this process needs soonest go first, each urgency its own
    request (a lane asset is as urgent as the most urgent of its lane descendants, so it never goes after
    them), so this process waits for what it needs, not for the references sent with it. With nothing to
    run beside anything else -> [("run", batch)]."""
    batch = list(batch)
    side = [k for k in batch if graph.get(k).tags.get(LANE_TAG)]
    main = [k for k in batch if not graph.get(k).tags.get(LANE_TAG)]
    if not side or not main:
        return [("run", batch)]
    members = set(batch)
    parents = {k: graph.get(k).parent_keys & members for k in batch}
    on_side = set(side)
    # urgency of a lane asset: the position in `main` of the first asset here that needs it or a lane descendant
    urgency = {k: len(main) for k in side}
    for i, key in enumerate(main):
        for p in parents[key] & on_side:
            urgency[p] = min(urgency[p], i)
    for key in reversed(side):
        for p in parents[key] & on_side:
            urgency[p] = min(urgency[p], urgency[key])
    done: set = set()
    requests: list[list] = []
    waited = 0
    actions: list = []
    pending = list(side)
    i = 0

    def sendable(key, stored) -> bool:
        return all(p in stored or p in on_side for p in parents[key])

    while i < len(main) or pending:
        # only a prefix of the pending lane assets in batch order can go: one that waits for an asset here
        # holds back its lane descendants
        ready = list(itertools.takewhile(lambda k: sendable(k, done), pending))
        ready.sort(key=lambda k: urgency[k])  # stable: batch order within one urgency
        for u in sorted({urgency[k] for k in ready}):
            request = [k for k in ready if urgency[k] == u]
            requests.append(request)
            actions.append(("send", request))
        pending = pending[len(ready):]
        sent = {k for r in requests for k in r}
        received = {k for r in requests[:waited] for k in r}
        run: list = []
        while i < len(main):
            key = main[i]
            needed = parents[key] & on_side - received
            if needed:
                if run or not needed <= sent:
                    break
                waited = 1 + max(n for n, r in enumerate(requests) if needed & set(r))
                actions.append(("wait", waited))
                received = {k for r in requests[:waited] for k in r}
                continue
            run.append(key)
            i += 1
            if pending and sendable(pending[0], done | set(run)):
                break  # the lane can start its next request once this run is stored
        if run:
            actions.append(("run", run))
            done |= set(run)
        elif not ready:
            raise RuntimeError(f"no lane schedule for {[k.to_user_string() for k in batch]}: not in topological order")
    if waited < len(requests):
        actions.append(("wait", len(requests)))
    if not any(a == "send" for a, _ in actions):
        return [("run", batch)]
    return actions


def _materialize_in_lanes(defs, instance, graph, batch, partition, run: PlanRun, progress, lane_command) -> None:
    """Materialize a batch with its side lane (`lane_schedule`) in a second process: started first, so its
    imports overlap the first run here; handed each request once what it needs is stored; waited for before
    what needs its results. Progress lines of both processes go through `progress`, one line at a time.
    Without a lane process (it could not start) the batch runs here, in order."""
    actions = lane_schedule(graph, batch)
    if len(actions) == 1:
        _materialize_batch(defs, instance, graph, batch, partition, run, progress)
        return
    lock = threading.Lock()

    def report(key: str, seconds: float, state: str) -> None:
        if progress:
            with lock:
                progress(key, seconds, state)

    try:
        lane = _Lane(lane_command, report)
    except OSError:
        _materialize_batch(defs, instance, graph, batch, partition, run, progress)
        return
    handed: set = set()  # checks given to the lane: not run here as well
    placed: set = set()  # assets run here or handed to the lane
    try:
        for action, arg in actions:
            if not run.success:
                break
            if action == "wait":
                lane.wait(arg, run)
                continue
            checks = guarding_checks(graph, arg, instance, partition) - run.checked - handed
            if action == "run":
                _materialize(defs, instance, arg, partition, run, report, checks)
            elif lane.send(arg, checks, partition):
                handed |= checks
            elif not lane.sent:
                # the lane process could not start: the rest of the batch runs here, in order
                _materialize_batch(defs, instance, graph, [k for k in batch if k not in placed], partition, run,
                                   report)
                return
            else:
                run.success = False
                run.error = run.error or "the side lane process ended while the plan was handing it assets"
            placed |= set(arg)
    finally:
        lane.close(run)


#: Line prefixes of a lane process's standard output: a finished step, and the outcome of a request.
_STEP, _RESULT = "semplan-lane-step\t", "semplan-lane-result\t"


class _Lane:
    """A lane process (`run_lane`, started by `lane_command`): its standard input takes request lines, its
    standard output gives step lines (passed to `progress`) and one result line per request, in order."""

    def __init__(self, command: Sequence[str], progress: Callable[[str, float, str], None]) -> None:
        self.proc = subprocess.Popen(list(command), stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        self.progress = progress
        self.results: list[dict] = []
        self.taken = 0
        self.sent = 0
        self.ended = False
        self.arrived = threading.Condition()
        self.reader = threading.Thread(target=self._read, daemon=True)
        self.reader.start()

    def _read(self) -> None:
        # drain the pipe to its end whatever printing does: a full pipe would stall the lane process
        for line in self.proc.stdout:
            try:
                if line.startswith(_STEP):
                    key, seconds, state = line[len(_STEP):].rstrip("\n").split("\t")
                    self.progress(key, float(seconds), state)
                elif line.startswith(_RESULT):
                    with self.arrived:
                        self.results.append(json.loads(line[len(_RESULT):]))
                        self.arrived.notify_all()
                else:
                    print(line, end="", flush=True)
            except (OSError, ValueError):
                continue
        with self.arrived:
            self.ended = True
            self.arrived.notify_all()

    def send(self, keys: Sequence[dg.AssetKey], checks, partition: str | None) -> bool:
        """Hand the lane its next request -> False when the lane process is gone (it failed to start)."""
        request = {"keys": [k.to_user_string() for k in keys], "partition": partition,
                   "checks": [[c.asset_key.to_user_string(), c.name] for c in checks]}
        try:
            self.proc.stdin.write(json.dumps(request) + "\n")
            self.proc.stdin.flush()
        except OSError:
            return False
        self.sent += 1
        return True

    def wait(self, n: int, run: PlanRun) -> None:
        """Wait until the lane has answered its first `n` requests, adding their outcomes to `run`; a lane
        that ends before fails the run."""
        with self.arrived:
            self.arrived.wait_for(lambda: len(self.results) >= n or self.ended)
        for result in self.results[self.taken:n]:
            run.stage_seconds.update(result["stage_seconds"])
            run.checked |= {dg.AssetCheckKey(dg.AssetKey.from_user_string(a), k) for a, k in result["checked"]}
            if not result["success"]:
                run.success = False
                run.error = run.error or result["error"]
        self.taken = max(self.taken, min(n, len(self.results)))
        if self.taken < n:
            run.success = False
            run.error = run.error or f"the side lane process ended without a result (exit {self.proc.wait()})"

    def close(self, run: PlanRun) -> None:
        """No more requests: the lane finishes what it was handed (its outcomes go to `run`) and exits."""
        try:
            self.proc.stdin.close()
        except OSError:
            pass
        self.proc.wait()
        self.reader.join()
        if self.taken < self.sent:
            self.wait(self.sent, run)


def run_lane(defs: dg.Definitions, instance: dg.DagsterInstance, site: str, request: dict) -> dict:
    """In a lane process: materialize one request's assets (and checks) of `site`'s partition, printing
    a step line per finished step -> the outcome (success, error, stage seconds, checks evaluated)."""
    run = PlanRun(site=site)

    def progress(key: str, seconds: float, state: str) -> None:
        print(f"{_STEP}{key}\t{seconds}\t{state}", flush=True)

    keys = [dg.AssetKey.from_user_string(k) for k in request["keys"]]
    checks = {dg.AssetCheckKey(dg.AssetKey.from_user_string(a), n) for a, n in request["checks"]}
    _materialize(defs, instance, keys, request["partition"], run, progress, checks)
    return {"success": run.success, "error": run.error, "stage_seconds": run.stage_seconds,
            "checked": [[c.asset_key.to_user_string(), c.name] for c in run.checked]}


def print_lane_result(result: dict) -> None:
    print(f"{_RESULT}{json.dumps(result)}", flush=True)


def guarding_checks(graph, keys: Sequence[dg.AssetKey], instance: dg.DagsterInstance | None = None,
                    partition: str | None = None) -> set:
    """Checks to run with `keys`: their own, plus the blocking checks of parents that are not re-run,
    so a mission is never written past a failed check because only the mission was missing. With an
    instance, a parent's check that already passed on the parent's current materialization (of
    `partition`) is not run again."""
    selected = set(keys)
    checks = {c for k in selected for c in graph.get(k).check_keys}
    for key in selected:
        for parent in graph.get(key).parent_keys - selected:
            if graph.has(parent):
                checks |= {c for c in graph.get(parent).check_keys if graph.get_check_spec(c).blocking
                           and not (instance is not None and _passed_on_latest(instance, c, partition))}
    return checks


def _passed_on_latest(instance: dg.DagsterInstance, check, partition: str | None) -> bool:
    """Whether the latest evaluation of `check` for `partition` passed and was made on the latest
    materialization of the asset it checks."""
    from dagster._core.event_api import PartitionKeyFilter
    from dagster._core.storage.asset_check_execution_record import AssetCheckExecutionRecordStatus

    latest = instance.event_log_storage.get_latest_asset_check_execution_by_key(
        [check], partition_filter=PartitionKeyFilter(key=partition)).get(check)
    if latest is None or latest.status != AssetCheckExecutionRecordStatus.SUCCEEDED or latest.evaluation is None:
        return False
    target = latest.evaluation.target_materialization_data
    done = instance.fetch_materializations(
        dg.AssetRecordsFilter(asset_key=check.asset_key, asset_partitions=[partition] if partition else None), limit=1)
    return target is not None and bool(done.records) and done.records[0].storage_id == target.storage_id


_LIBC = ctypes.CDLL(ctypes.util.find_library("c")) if os.name == "posix" else None


def release_free_heap() -> None:
    """Give the C heap's free pages back to the system (glibc `malloc_trim`; nothing elsewhere). Run after
    each step: a step's freed numpy / GEOS / open3d temporaries otherwise stay resident, and every later
    step's peak stacks on them (issue 18: ~150 MB kept after terrain_polygons on a 147k-face site)."""
    trim = getattr(_LIBC, "malloc_trim", None)
    if trim is not None:
        trim(0)


def _materialize(defs, instance, keys, partition, run: PlanRun, progress, checks) -> None:
    job = defs.resolve_implicit_global_asset_job_def().get_subset(asset_selection=set(keys),
                                                                  asset_check_selection=checks)
    run_id = str(uuid.uuid4())
    clock = StepClock()

    def on_event(record) -> None:
        """Called by the instance for each event it stores for this run: one progress line per finished step."""
        step = clock.feed(record)
        if step is None:
            return
        key, start, end, ok = step
        run.stage_seconds[key] = end - start
        release_free_heap()
        if progress:
            progress(key, end - start, "ok" if ok else "FAILED")

    instance.add_event_listener(run_id, on_event)
    with _partitions_read_once(instance), _outputs_not_captured():
        result = job.execute_in_process(instance=instance, partition_key=partition, run_config=QUIET, run_id=run_id,
                                        tags={"semplan/pid": str(os.getpid()), "semplan/host": socket.gethostname()},
                                        raise_on_error=False)
    run.checked |= checks
    if not result.success:
        run.success = False
        run.error = _failure_message(result)


@contextmanager
def _outputs_not_captured():
    """Within the block, `execute_in_process` does not keep every step's output value in memory until the
    run ends (Dagster captures them for `ExecuteInProcessResult.output_for_node`, which a plan never
    reads: the IO manager has stored each output, and later steps load their inputs from the store).
    Captured, a plan's outputs stack on every later step's peak (issue 18: ~40 MB more resident at the
    end of a 147k-face plan). Dagster's internal switch (`output_capturing_enabled`) is set off; where
    that internal is missing, outputs are captured as before."""
    from dagster._core.execution import execute_in_process as module

    capture = getattr(module, "core_execute_in_process", None)
    if capture is None:
        yield
        return

    def without_capture(*args, **kwargs):
        kwargs["output_capturing_enabled"] = False
        return capture(*args, **kwargs)

    module.core_execute_in_process = without_capture
    try:
        yield
    finally:
        module.core_execute_in_process = capture


@contextmanager
def _partitions_read_once(instance: dg.DagsterInstance):
    """Within the block, `instance.has_dynamic_partition` asks the storage once per partition found: Dagster
    asks it again for every input of every step (a query each), and a registered site partition stays
    registered while the run lasts (an absent one is asked again)."""
    ask = instance.has_dynamic_partition
    found: set[tuple[str, str]] = set()

    def has_dynamic_partition(partitions_def_name: str, partition_key: str) -> bool:
        if (partitions_def_name, partition_key) in found:
            return True
        present = ask(partitions_def_name=partitions_def_name, partition_key=partition_key)
        if present:
            found.add((partitions_def_name, partition_key))
        return present

    instance.has_dynamic_partition = has_dynamic_partition
    try:
        yield
    finally:
        del instance.has_dynamic_partition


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
