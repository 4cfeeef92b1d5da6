"""The plan state the CLI records after a full plan (semplan_dag.uptodate): the same state is up to date;
a changed parameter section names only its own source, so the planner resolves only what depends on it;
another setup (artifact store) or a failed plan gives no answer (everything is resolved)."""

from __future__ import annotations

from semplan_dag.sites import SiteInputs
from semplan_dag.uptodate import changed_sources, is_up_to_date, plan_state, record_plan


def _site(tmp_path) -> SiteInputs:
    folder = tmp_path / "sites" / "tiny"
    folder.mkdir(parents=True)
    # only the bytes are hashed here: no mesh is read
    (folder / "mesh.ply").write_bytes(b"ply\nformat ascii 1.0\nend_header\n")
    (folder / "site.toml").write_text("[route]\nspeed_m_s = 5.0\n")
    return SiteInputs("tiny", folder / "mesh.ply", folder / "site.toml")


def test_changed_sources_since_the_last_full_plan(tmp_path, isolated_state, set_key):
    instance, _ = isolated_state
    site = _site(tmp_path)
    artifacts, sites_dir = str(tmp_path / "artifacts"), str(tmp_path / "sites")
    state = plan_state(site, artifacts, sites_dir)
    assert changed_sources(instance, site, state) is None and not is_up_to_date(instance, site, state)

    record_plan(instance, site, state)
    assert is_up_to_date(instance, site, state) and changed_sources(instance, site, state) == set()

    set_key(site.params_file, "route", "speed_m_s", "6.0")
    rerouted = plan_state(site, artifacts, sites_dir)
    assert not is_up_to_date(instance, site, rerouted)
    assert changed_sources(instance, site, rerouted) == {"route_params"}

    (site.mesh).write_bytes(site.mesh.read_bytes() + b"\n")
    assert changed_sources(instance, site, plan_state(site, artifacts, sites_dir)) == {"route_params", "site_mesh"}

    # another artifact store: what is stored there is unknown
    assert changed_sources(instance, site, plan_state(site, str(tmp_path / "other"), sites_dir)) is None
    # a failed plan forgets the state
    record_plan(instance, site, None)
    assert changed_sources(instance, site, rerouted) is None
