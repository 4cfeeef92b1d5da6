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
