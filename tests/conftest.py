"""Shared fixtures: small synthetic sites and an isolated Dagster instance per test.

Test modules never import each other (nor this file): every shared helper is a fixture here or in
tests/dag/conftest.py, so a plain `pytest` call collects every module without `tests` on the path.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

# Tests never touch the developer's .semplan state or DAGSTER_HOME.
os.environ.setdefault("SEMPLAN_TESTING", "1")
# Commands the tests start plan in their own process and leave no warm worker behind; test_worker.py
# turns the worker on for its own commands.
os.environ.setdefault("SEMPLAN_WORKER", "0")


@pytest.fixture(scope="session")
def small_site_params():
    from semplan_ops.core.params import SynthParams

    return SynthParams(size_m=80.0, n_buildings=2, include_tower=False)


@pytest.fixture()
def isolated_state(tmp_path, monkeypatch):
    """A fresh state folder and Dagster instance (DAGSTER_HOME under it) for one test."""
    import dagster as dg

    state = tmp_path / "state"
    state.mkdir()
    home = state / "dagster"
    home.mkdir()
    monkeypatch.setenv("DAGSTER_HOME", str(home))
    with dg.instance_for_test(temp_dir=str(home)) as instance:
        yield instance, state


@pytest.fixture(scope="session")
def make_site():
    """make_site(root, name, seed, synth_params, toml_extra="") writes a synthetic site folder
    `<root>/<name>` (mesh.ply + site.toml, `toml_extra` appended to the toml) and returns it."""
    from semplan_ops.synthetic.generator import synth_site_dir

    def make(root: Path, name: str, seed: int, params, toml_extra: str = "") -> Path:
        folder = synth_site_dir(seed, root / name, params, name=name)
        if toml_extra:
            with open(Path(folder) / "site.toml", "a") as fh:
                fh.write("\n" + toml_extra + "\n")
        return Path(folder)

    return make


@pytest.fixture(scope="session")
def set_key():
    """set_key(toml, section, key, value) sets `[section] key = value` (value as TOML source) in a site.toml."""
    import tomllib

    import tomli_w

    def put(toml: Path, section: str, key: str, value: str) -> None:
        data = tomllib.loads(toml.read_text())
        data.setdefault(section, {})[key] = tomllib.loads(f"v = {value}")["v"]
        toml.write_text(tomli_w.dumps(data))

    return put
