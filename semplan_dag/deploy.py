"""Instance configuration for local deployments (dagster.yaml under DAGSTER_HOME)."""

from __future__ import annotations

import os
from collections import OrderedDict
from contextlib import contextmanager
from pathlib import Path

INSTANCE_YAML = """\
# semplan instance: queued runs with a concurrency limit.
run_coordinator:
  module: dagster.core.run_coordinator
  class: QueuedRunCoordinator
  config:
    max_concurrent_runs: {max_runs}
telemetry:
  enabled: false
"""


def write_instance_config(path: Path) -> None:
    """Write dagster.yaml; the run concurrency limit comes from SEMPLAN_MAX_CONCURRENT_RUNS (default 2)."""
    max_runs = int(os.environ.get("SEMPLAN_MAX_CONCURRENT_RUNS", "2"))
    path.write_text(INSTANCE_YAML.format(max_runs=max_runs))


def tune_plan_process_storage() -> None:
    """In a `semplan plan` (or lane) process: make the instance's SQLite storage cheap per event.
    Dagster's defaults suit a long-lived server; a plan process stores ~400 events and makes ~1,600
    event-log queries in half a minute, and paid 0.1-0.3 s of bookkeeping per step for them. Changes
    nothing that is stored. Repeated calls do nothing."""
    _commit_sqlite_without_fsync()
    load_migration_scripts_once()
    _reuse_event_log_connections()


def _sqlite_without_fsync(dbapi_connection, _record) -> None:
    import sqlite3

    if isinstance(dbapi_connection, sqlite3.Connection):
        dbapi_connection.execute("PRAGMA synchronous = OFF")


def _commit_sqlite_without_fsync() -> None:
    """Commit the instance's SQLite databases (run and event log storage) without waiting for the disk
    (PRAGMA synchronous = OFF on every SQLite connection SQLAlchemy opens).

    Dagster stores every event of a run with its own commit, about 200 for a [route] re-plan, and each
    fsync costs 3-30 ms on a busy disk. A killed `semplan plan` still leaves consistent databases (the
    data is with the operating system); only an operating-system crash or power loss right after a plan
    could lose its last events, and the artifacts it describes are re-made by the next plan."""
    from sqlalchemy import event
    from sqlalchemy.engine import Engine

    if not event.contains(Engine, "connect", _sqlite_without_fsync):
        event.listen(Engine, "connect", _sqlite_without_fsync)


#: Alembic's own ScriptDirectory.from_config (set once it is replaced), and the directories it built, by
#: (class, script location, version locations).
_BUILD_SCRIPT_DIRECTORY: list = []
_SCRIPT_DIRECTORIES: dict = {}


def load_migration_scripts_once() -> None:
    """Load Dagster's alembic migration scripts once, not twice per run.

    Dagster's SQLite event log keeps one database per run; creating it checks and stamps its alembic
    revision, and each of the two builds a ScriptDirectory that imports all ~90 migration scripts again.
    The scripts are files of the installed package, so one ScriptDirectory per script location serves
    every run."""
    from alembic.script import ScriptDirectory

    built = ScriptDirectory.__dict__["from_config"].__func__
    if built is not _cached_script_directory:
        _BUILD_SCRIPT_DIRECTORY[:] = [built]
        ScriptDirectory.from_config = classmethod(_cached_script_directory)


def _cached_script_directory(cls, config):
    key = (cls, config.get_main_option("script_location"), config.get_main_option("version_locations"))
    if key not in _SCRIPT_DIRECTORIES:
        _SCRIPT_DIRECTORIES[key] = _BUILD_SCRIPT_DIRECTORY[0](cls, config)
    return _SCRIPT_DIRECTORIES[key]


#: Open event-log engines of this process by database (most recently used last), the process they
#: belong to, and those inherited from a parent across fork (kept, never used or closed: closing a SQLite
#: connection opened by another process can release that process's locks).
_ENGINES: OrderedDict = OrderedDict()
_ENGINES_PID = [os.getpid()]
_INHERITED: list = []
#: Run databases kept open at once; a run's database is queried only while it runs.
_MAX_OPEN = 8


def _reuse_event_log_connections() -> None:
    """Keep one SQLite connection per event-log database open, not one per query.

    Dagster's SQLite event log builds an engine and opens the database file for every query (every stored
    event, every step input's latest version), running the connection pragmas each time. Here each
    database keeps its engine and each thread its connection (SingletonThreadPool); SQLite's locking
    still serializes writers across processes, and a query outside a transaction sees the latest commit."""
    from dagster._core.storage.event_log.sqlite.sqlite_event_log import SqliteEventLogStorage

    if SqliteEventLogStorage.__dict__["_connect"] is not _connect_reusing:
        SqliteEventLogStorage._connect = _connect_reusing


def _event_log_engine(conn_string: str):
    from dagster._core.storage.sql import create_engine
    from dagster._core.storage.sqlite import SQLITE_BUSY_TIMEOUT_SECONDS
    from sqlalchemy.pool import SingletonThreadPool

    if _ENGINES_PID[0] != os.getpid():
        _INHERITED.extend(_ENGINES.values())
        _ENGINES.clear()
        _ENGINES_PID[0] = os.getpid()
    engine = _ENGINES.pop(conn_string, None)
    if engine is None:
        engine = create_engine(conn_string, poolclass=SingletonThreadPool,
                               connect_args={"timeout": SQLITE_BUSY_TIMEOUT_SECONDS})
    _ENGINES[conn_string] = engine
    while len(_ENGINES) > _MAX_OPEN:
        _ENGINES.popitem(last=False)[1].dispose()
    return engine


@contextmanager
def _connect_reusing(self, shard: str):
    # SqliteEventLogStorage._connect with a kept engine (Dagster's makes and disposes one per call)
    with self._db_lock:
        engine = _event_log_engine(self.conn_string_for_shard(shard))
        if shard not in self._initialized_dbs:
            self._initdb(engine)
            self._initialized_dbs.add(shard)
        with engine.connect() as conn:
            with conn.begin():
                yield conn
