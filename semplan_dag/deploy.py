"""Instance configuration for local deployments (dagster.yaml under DAGSTER_HOME)."""

from __future__ import annotations

import os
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


def _sqlite_without_fsync(dbapi_connection, _record) -> None:
    import sqlite3

    if isinstance(dbapi_connection, sqlite3.Connection):
        dbapi_connection.execute("PRAGMA synchronous = OFF")


def commit_sqlite_without_fsync() -> None:
    """In this process, commit the instance's SQLite databases (run and event log storage) without
    waiting for the disk (PRAGMA synchronous = OFF on every SQLite connection SQLAlchemy opens).

    Dagster stores every event of a run with its own commit, about 200 for a [route] re-plan, and each
    fsync costs 3-30 ms on a busy disk. A killed `semplan plan` still leaves consistent databases (the
    data is with the operating system); only an operating-system crash or power loss right after a plan
    could lose its last events, and the artifacts it describes are re-made by the next plan."""
    from sqlalchemy import event
    from sqlalchemy.engine import Engine

    if not event.contains(Engine, "connect", _sqlite_without_fsync):
        event.listen(Engine, "connect", _sqlite_without_fsync)
