"""Fixtures of the Dagster tests: a small semantic model and the asset scope of a [route] change."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def test_model():
    """A small, quick semantic model (60 trees on two synthetic tiles)."""
    from semplan_dag.defs.semantics import ModelConfig

    return ModelConfig(n_estimators=60, training_seeds=[9101, 9102], tile_size_m=200.0)


@pytest.fixture(scope="session")
def route_and_after():
    """Assets a [route] change may re-run: the route, the mission and the report (not the view evaluations,
    not the baselines)."""
    return frozenset({"energy_graph", "aco_route", "flight_mission", "plan_report"})
