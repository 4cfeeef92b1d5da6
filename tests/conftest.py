"""Shared fixtures: small synthetic sites and an isolated Dagster instance per test module."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

# Tests never touch the developer's .semplan state or DAGSTER_HOME.
os.environ.setdefault("SEMPLAN_TESTING", "1")


@pytest.fixture(scope="session")
def small_site_params():
    from semplan_ops.core.params import SynthParams

    return SynthParams(size_m=80.0, n_buildings=2, include_tower=False)


@pytest.fixture()
def isolated_state(tmp_path, monkeypatch):
    """A fresh state folder, artifact store and Dagster instance for one test."""
    import dagster as dg

    state = tmp_path / "state"
    state.mkdir()
    monkeypatch.setenv("SEMPLAN_STATE_DIR", str(state))
    home = state / "dagster"
    home.mkdir()
    monkeypatch.setenv("DAGSTER_HOME", str(home))
    with dg.instance_for_test(temp_dir=str(home)) as instance:
        yield instance, state


def make_site(root: Path, name: str, seed: int, params, toml_extra: str = "") -> Path:
    """Write a synthetic site folder `<root>/<name>` and return it."""
    from semplan_ops.synthetic.generator import synth_site_dir

    folder = synth_site_dir(seed, root / name, params, name=name)
    if toml_extra:
        with open(Path(folder) / "site.toml", "a") as fh:
            fh.write("\n" + toml_extra + "\n")
    return Path(folder)
