#!/usr/bin/env bash
# A throwaway semplan cluster on loopback: PostgreSQL (instance storage), Redis (celery broker and result
# backend) and two dagster-celery workers, all under one state folder.
#
#   deploy/cluster.sh start [DIR]   start everything; DIR defaults to a new /tmp/semplan-cluster.XXXXXX.
#                                   Prints DIR; DIR/cluster.env holds the exports a client needs
#                                   (DAGSTER_HOME, SEMPLAN_PG_URL, SEMPLAN_CELERY_BROKER, ...).
#   deploy/cluster.sh stop DIR      stop every process started under DIR and delete DIR.
#   deploy/cluster.sh check         exit 0 when redis-server and PostgreSQL's initdb/pg_ctl are installed.
#
# Workers and clients read SEMPLAN_SITES_DIR / SEMPLAN_ARTIFACTS (shared storage) and the optional
# SEMPLAN_MODEL_* settings from the environment of `start` (see deploy/cluster_defs.py).
# SEMPLAN_PG_URL names the psycopg2 driver explicitly: SQLAlchemy 2.1 defaults `postgresql://` to psycopg 3,
# which dagster-postgres does not install. PostgreSQL refuses to run as root: when started by root, the database runs as the `postgres` user.
set -euo pipefail

HERE="$(cd "$(dirname "$0")" && pwd)"
REPO="$(dirname "$HERE")"
VENV_BIN="${SEMPLAN_VENV_BIN:-$REPO/.venv/bin}"
N_WORKERS="${SEMPLAN_CELERY_WORKERS:-2}"

pg_bin() {
  # Debian installs the server binaries under /usr/lib/postgresql/<version>/bin, not on PATH
  local name="$1" found
  found="$(command -v "$name" 2>/dev/null || true)"
  if [ -z "$found" ]; then
    found="$(ls -d /usr/lib/postgresql/*/bin/"$name" 2>/dev/null | sort -V | tail -n 1 || true)"
  fi
  [ -n "$found" ] && echo "$found"
}

check() {
  command -v redis-server >/dev/null 2>&1 || { echo "redis-server not installed (apt-get install redis-server)"; return 1; }
  pg_bin initdb >/dev/null || { echo "PostgreSQL initdb not installed (apt-get install postgresql)"; return 1; }
  pg_bin pg_ctl >/dev/null || { echo "PostgreSQL pg_ctl not installed (apt-get install postgresql)"; return 1; }
  [ -x "$VENV_BIN/dagster-celery" ] || { echo "dagster-celery not installed (pip install -e '.[cluster]')"; return 1; }
}

free_port() {
  "$VENV_BIN/python" -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'
}

as_db_user() {
  # run a PostgreSQL server command as the owner of the data folder
  if [ "$(id -u)" = 0 ]; then runuser -u postgres -- "$@"; else "$@"; fi
}

wait_for() {
  local what="$1" seconds="$2"; shift 2
  local t=0
  until "$@" >/dev/null 2>&1; do
    t=$((t + 1))
    if [ "$t" -ge "$seconds" ]; then echo "cluster: $what did not come up in ${seconds}s" >&2; return 1; fi
    sleep 1
  done
}

worker_ready() {
  # ready when its log says so; a dead worker fails at once instead of waiting out the deadline
  local dir="$1" i="$2"
  grep -q "ready\." "$dir/logs/worker$i.log" && return 0
  kill -0 "$(cat "$dir/pids/worker$i.pid")" 2>/dev/null || { echo "cluster: celery worker $i exited" >&2; exit 4; }
  return 1
}

start() {
  check >/dev/null || { check; exit 3; }
  local dir="${1:-}"
  if [ -z "$dir" ]; then dir="$(mktemp -d /tmp/semplan-cluster.XXXXXX)"; else mkdir -p "$dir"; fi
  dir="$(cd "$dir" && pwd)"
  chmod 755 "$dir"   # the postgres user must reach its data folder
  mkdir -p "$dir/logs" "$dir/pids" "$dir/dagster_home"
  # a failed start shows the logs' tails and leaves nothing running
  trap 'code=$?; if [ "$code" != 0 ]; then tail -n 15 "'"$dir"'"/logs/*.log >&2 || true; stop "'"$dir"'"; fi' EXIT

  local pg_port redis_port user
  pg_port="$(free_port)"; redis_port="$(free_port)"
  user="semplan"

  # PostgreSQL: a fresh cluster, trust auth on loopback only, socket inside DIR
  mkdir -p "$dir/pg" "$dir/pgsock"
  if [ "$(id -u)" = 0 ]; then chown postgres: "$dir/pg" "$dir/pgsock"; touch "$dir/logs/postgres.log"; chown postgres: "$dir/logs/postgres.log"; fi
  as_db_user "$(pg_bin initdb)" -D "$dir/pg" -U "$user" -A trust -E UTF8 >"$dir/logs/initdb.log" 2>&1
  as_db_user "$(pg_bin pg_ctl)" -D "$dir/pg" -l "$dir/logs/postgres.log" -w -t 60 \
    -o "-p $pg_port -c listen_addresses=127.0.0.1 -k $dir/pgsock -c max_connections=100 -c fsync=off" start \
    >"$dir/logs/pg_ctl.log" 2>&1
  echo "$pg_port" >"$dir/pids/postgres.port"
  wait_for "postgresql" 60 "$(pg_bin pg_isready)" -h 127.0.0.1 -p "$pg_port"
  "$(pg_bin createdb)" -h 127.0.0.1 -p "$pg_port" -U "$user" semplan

  # Redis: broker and result backend, no persistence
  setsid redis-server --port "$redis_port" --bind 127.0.0.1 --save "" --appendonly no --dir "$dir" \
    >"$dir/logs/redis.log" 2>&1 &
  echo $! >"$dir/pids/redis.pid"
  wait_for "redis" 30 "$VENV_BIN/python" -c "import redis; redis.Redis(port=$redis_port).ping()"

  cp "$HERE/dagster.yaml" "$dir/dagster_home/dagster.yaml"
  cat >"$dir/celery.yaml" <<EOF
execution:
  config:
    broker: redis://127.0.0.1:$redis_port/0
    backend: redis://127.0.0.1:$redis_port/1
EOF
  cat >"$dir/cluster.env" <<EOF
export DAGSTER_HOME="$dir/dagster_home"
export SEMPLAN_PG_URL="postgresql+psycopg2://$user@127.0.0.1:$pg_port/semplan"
export SEMPLAN_MAX_CONCURRENT_RUNS="${SEMPLAN_MAX_CONCURRENT_RUNS:-2}"
export SEMPLAN_CELERY_BROKER="redis://127.0.0.1:$redis_port/0"
export SEMPLAN_CELERY_BACKEND="redis://127.0.0.1:$redis_port/1"
export SEMPLAN_CLUSTER_DIR="$dir"
EOF
  # shellcheck disable=SC1091
  . "$dir/cluster.env"

  # dagster-celery workers, one process group each; they load deploy/cluster_defs.py from the run's pointer
  local i
  for i in $(seq 1 "$N_WORKERS"); do
    PATH="$VENV_BIN:$PATH" setsid "$VENV_BIN/dagster-celery" worker start -A dagster_celery.app \
      -y "$dir/celery.yaml" -n "semplan-w$i" -l INFO -- --concurrency=1 >"$dir/logs/worker$i.log" 2>&1 &
    echo $! >"$dir/pids/worker$i.pid"
  done
  for i in $(seq 1 "$N_WORKERS"); do
    wait_for "celery worker $i" 180 worker_ready "$dir" "$i"
  done
  trap - EXIT
  echo "$dir"
}

stop() {
  local dir="${1:?usage: cluster.sh stop DIR}"
  [ -d "$dir" ] || return 0
  local pidfile pid
  for pidfile in "$dir"/pids/*.pid; do
    [ -e "$pidfile" ] || continue
    pid="$(cat "$pidfile")"
    kill -TERM -- "-$pid" 2>/dev/null || true
  done
  sleep 2
  for pidfile in "$dir"/pids/*.pid; do
    [ -e "$pidfile" ] || continue
    pid="$(cat "$pidfile")"
    kill -KILL -- "-$pid" 2>/dev/null || true
  done
  if [ -f "$dir/pg/postmaster.pid" ]; then
    as_db_user "$(pg_bin pg_ctl)" -D "$dir/pg" -m immediate -w stop >/dev/null 2>&1 || true
  fi
  rm -rf "$dir"
}

case "${1:-}" in
  start) shift; start "$@" ;;
  stop) shift; stop "$@" ;;
  check) check ;;
  *) echo "usage: $0 start [DIR] | stop DIR | check" >&2; exit 2 ;;
esac
