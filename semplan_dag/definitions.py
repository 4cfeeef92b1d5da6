"""The Dagster code location: every asset, check, sensor, schedule and resource of semplan."""

from __future__ import annotations

import os

import dagster as dg

from semplan_dag.defs import checks, closure, mesh, mission, report, route, safety, schedules, semantics, sensors, sources, targets, viewpoints
from semplan_dag.defs.semantics import ModelConfig
from semplan_dag.defs.common import IO_MANAGER_KEY
from semplan_dag.io_manager import SemplanIOManager
from semplan_dag.sites import SiteStore

ASSET_MODULES = [mesh, semantics, targets, viewpoints, safety, closure, route, mission, report, checks]


def model_config_from_env() -> ModelConfig:
    """Semantic-model training settings: SEMPLAN_TRAINING_DIR (SUM-format tiles), SEMPLAN_MODEL_TREES,
    SEMPLAN_MODEL_SEEDS (comma-separated synthetic tile seeds), SEMPLAN_MODEL_TILE_M; defaults = the
    paper's forest on four 200 m synthetic tiles."""
    env = os.environ
    defaults = ModelConfig()
    seeds = env.get("SEMPLAN_MODEL_SEEDS")
    return ModelConfig(
        training_dir=env.get("SEMPLAN_TRAINING_DIR", ""),
        n_estimators=int(env.get("SEMPLAN_MODEL_TREES", defaults.n_estimators)),
        training_seeds=[int(x) for x in seeds.split(",")] if seeds else defaults.training_seeds,
        tile_size_m=float(env.get("SEMPLAN_MODEL_TILE_M", defaults.tile_size_m)),
    )


def build_definitions(sites_dir: str | None = None, artifacts_dir: str | None = None,
                      model: ModelConfig | None = None) -> dg.Definitions:
    """Definitions with the sites folder, artifact store and model training taken from arguments or the
    environment (SEMPLAN_SITES_DIR, default data/sites; SEMPLAN_ARTIFACTS, default .semplan/artifacts;
    SEMPLAN_TRAINING_DIR, SUM-format training tiles, default none)."""
    sites_dir = sites_dir or os.environ.get("SEMPLAN_SITES_DIR", "data/sites")
    artifacts_dir = artifacts_dir or os.environ.get("SEMPLAN_ARTIFACTS", ".semplan/artifacts")
    model = model or model_config_from_env()
    assets = [sources.site_mesh, *sources.param_sources]
    checks = []
    for module in ASSET_MODULES:
        assets += dg.load_assets_from_modules([module])
        checks += dg.load_asset_checks_from_modules([module])
    return dg.Definitions(
        assets=assets,
        asset_checks=checks,
        sensors=[sensors.site_sensor, sensors.automation_sensor],
        schedules=[schedules.build_replan_schedule(os.environ.get("SEMPLAN_REPLAN_CRON", "0 2 * * *"))],
        resources={IO_MANAGER_KEY: SemplanIOManager(base_path=artifacts_dir), "sites": SiteStore(sites_dir=sites_dir),
                   "model_config": model},
    )


defs = build_definitions()
