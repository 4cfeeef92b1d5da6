#!/usr/bin/env bash
# `make cluster-demo`: start the loopback cluster (PostgreSQL, Redis, two dagster-celery workers), plan three
# small synthetic sites through the celery executor, print where the artifacts are, and stop the cluster.
# The sites and artifacts stay in SEMPLAN_DEMO_DIR (default out/cluster-demo) for inspection.
set -euo pipefail

HERE="$(cd "$(dirname "$0")" && pwd)"
REPO="$(dirname "$HERE")"
PY="$REPO/.venv/bin/python"
DEMO="${SEMPLAN_DEMO_DIR:-$REPO/out/cluster-demo}"

bash "$HERE/cluster.sh" check
rm -rf "$DEMO"
mkdir -p "$DEMO/sites"
for seed in 1 2 3; do
  "$PY" -c "
from semplan_ops.core.params import SynthParams
from semplan_ops.synthetic.generator import synth_site_dir
folder = synth_site_dir($seed, '$DEMO/sites/site$seed', SynthParams(size_m=80.0, n_buildings=2, include_tower=False))
# small demo sites: the route's blocking building-coverage check is off (the demo shows the engine, not plan quality)
open(folder / 'site.toml', 'a').write('\\n[report]\\nbuilding_coverage_min = 0.0\\n')
"
done

export SEMPLAN_SITES_DIR="$DEMO/sites" SEMPLAN_ARTIFACTS="$DEMO/artifacts" SEMPLAN_STATE_DIR="$DEMO/state"
# a smaller semantic model than the paper's 200 trees on 4 tiles keeps the demo to minutes
export SEMPLAN_MODEL_ESTIMATORS="${SEMPLAN_MODEL_ESTIMATORS:-60}" SEMPLAN_MODEL_SEEDS="${SEMPLAN_MODEL_SEEDS:-9101,9102}"

CLUSTER_DIR="$(bash "$HERE/cluster.sh" start | tail -n 1)"
trap 'bash "$HERE/cluster.sh" stop "$CLUSTER_DIR"; echo "cluster stopped"' EXIT
echo "cluster up in $CLUSTER_DIR (PostgreSQL, Redis, 2 celery workers)"
# shellcheck disable=SC1091
. "$CLUSTER_DIR/cluster.env"
cd "$REPO"
"$PY" "$HERE/plan_cluster.py" --sites-dir "$SEMPLAN_SITES_DIR"
echo "artifacts: $SEMPLAN_ARTIFACTS"
