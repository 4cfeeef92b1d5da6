"""Cluster code location: semplan's Definitions with every run's steps executed on dagster-celery workers.

The asset graph, sensors and resources are exactly `semplan_dag.definitions.build_definitions()`; only the
executor differs. Workers and the process that orchestrates a run load this same file (the run carries a
pointer to it), so both read the same environment:

  SEMPLAN_SITES_DIR, SEMPLAN_ARTIFACTS   sites folder and artifact store (shared storage: NFS path or s3://...)
  SEMPLAN_CELERY_BROKER                  e.g. redis://127.0.0.1:6379/0
  SEMPLAN_CELERY_BACKEND                 result backend, e.g. redis://127.0.0.1:6379/1
  SEMPLAN_MODEL_ESTIMATORS, SEMPLAN_MODEL_SEEDS (comma list), SEMPLAN_MODEL_TILE_M
                                         optional: a smaller semantic model for demos and tests

Use as a workspace entry (`python_file: deploy/cluster_defs.py`) for `dagster-webserver` / `dagster-daemon`,
or through `deploy/plan_cluster.py`, which plans sites from the command line.
"""

from __future__ import annotations

import os

import dagster as dg
from dagster_celery import celery_executor

from semplan_dag.definitions import build_definitions
from semplan_dag.defs.semantics import ModelConfig


def celery_config() -> dict:
    """Executor config of the celery executor from the environment (broker and result backend)."""
    broker = os.environ.get("SEMPLAN_CELERY_BROKER", "redis://127.0.0.1:6379/0")
    return {"broker": broker, "backend": os.environ.get("SEMPLAN_CELERY_BACKEND", broker)}


def model_config() -> ModelConfig:
    """The semantic model's training settings; defaults are the paper's, env vars shrink them for demos."""
    defaults = ModelConfig()
    seeds = os.environ.get("SEMPLAN_MODEL_SEEDS")
    return ModelConfig(
        training_dir=os.environ.get("SEMPLAN_TRAINING_DIR", ""),
        n_estimators=int(os.environ.get("SEMPLAN_MODEL_ESTIMATORS", defaults.n_estimators)),
        training_seeds=[int(s) for s in seeds.split(",")] if seeds else defaults.training_seeds,
        tile_size_m=float(os.environ.get("SEMPLAN_MODEL_TILE_M", defaults.tile_size_m)),
    )


defs = dg.Definitions.merge(
    build_definitions(model=model_config()),
    dg.Definitions(executor=celery_executor.configured(celery_config(), name="semplan_celery")),
)

