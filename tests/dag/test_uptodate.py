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


def test_a_changed_texture_atlas_changes_the_mesh_version(tmp_path):
    from semplan_dag.sites import file_version, mesh_version, texture_files

    folder = tmp_path / "site"
    folder.mkdir()
    ply = folder / "mesh.ply"
    ply.write_bytes(b"ply\nformat binary_little_endian 1.0\ncomment TextureFile atlas_0.jpg\n"
                    b"element vertex 0\nend_header\n\x00\x01")
    (folder / "atlas_0.jpg").write_bytes(b"first")
    (folder / "unrelated.jpg").write_bytes(b"x")
    assert texture_files(ply) == [folder / "atlas_0.jpg"]
    before = mesh_version(ply)
    (folder / "unrelated.jpg").write_bytes(b"y")
    assert mesh_version(ply) == before
    (folder / "atlas_0.jpg").write_bytes(b"second")
    assert mesh_version(ply) != before

    # OBJ: the material library and the images it names
    obj = folder / "mesh.obj"
    obj.write_text("mtllib mesh.mtl\nv 0 0 0\n")
    (folder / "mesh.mtl").write_text("newmtl roof\nKd 1 1 1\nmap_Kd -s 1 1 1 roof.png\n")
    (folder / "roof.png").write_bytes(b"a")
    assert texture_files(obj) == [folder / "mesh.mtl", folder / "roof.png"]
    before = mesh_version(obj)
    (folder / "roof.png").write_bytes(b"b")
    assert mesh_version(obj) != before

    # an untextured mesh keeps the plain file hash (existing stores stay fresh)
    plain = folder / "plain.ply"
    plain.write_bytes(b"ply\nformat ascii 1.0\nelement vertex 0\nend_header\n")
    assert texture_files(plain) == [] and mesh_version(plain) == file_version(plain)


def test_a_fence_change_leaves_the_energy_models_mission_keys(tmp_path):
    from semplan_dag.sites import param_versions

    toml = tmp_path / "site.toml"
    toml.write_text("[mission]\nfence_margin_m = 10.0\n")
    before = param_versions(toml)
    toml.write_text("[mission]\nfence_margin_m = 30.0\n")
    fenced = param_versions(toml)
    assert {k for k in before if before[k] != fenced[k]} == {"mission_params"}
    toml.write_text("[mission]\nfence_margin_m = 30.0\nsettle_s = 0.3\n")
    settled = param_versions(toml)
    assert {k for k in fenced if fenced[k] != settled[k]} == {"mission_settle_params"}
