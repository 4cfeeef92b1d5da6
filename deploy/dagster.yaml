# semplan cluster instance (DAGSTER_HOME/dagster.yaml): the instance lives on PostgreSQL, runs are queued
# with a concurrency limit, and each run's steps execute on dagster-celery workers (see cluster_defs.py).
# Every value comes from the environment, so one file serves the loopback demo and a real deployment:
#   SEMPLAN_PG_URL               postgresql://USER[:PASSWORD]@HOST:PORT/DB
#   SEMPLAN_MAX_CONCURRENT_RUNS  runs the daemon lets execute at once (queued runs wait)
run_storage:
  module: dagster_postgres.run_storage
  class: PostgresRunStorage
  config:
    postgres_url:
      env: SEMPLAN_PG_URL
event_log_storage:
  module: dagster_postgres.event_log
  class: PostgresEventLogStorage
  config:
    postgres_url:
      env: SEMPLAN_PG_URL
schedule_storage:
  module: dagster_postgres.schedule_storage
  class: PostgresScheduleStorage
  config:
    postgres_url:
      env: SEMPLAN_PG_URL
run_coordinator:
  module: dagster.core.run_coordinator
  class: QueuedRunCoordinator
  config:
    max_concurrent_runs:
      env: SEMPLAN_MAX_CONCURRENT_RUNS
telemetry:
  enabled: false
