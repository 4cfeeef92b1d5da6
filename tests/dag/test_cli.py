"""`semplan` CLI: bad input gives one clear line and a non-zero exit, and never harms a good artifact."""

from __future__ import annotations

import numpy as np
import pytest
from upath import UPath

from semplan_dag.cli import main
from semplan_dag.io_manager import read_bundle


def _plan(capsys, *args):
    code = main(["plan", *args])
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture()
def site(tmp_path, isolated_state, small_site_params, make_site):
    sites = tmp_path / "sites"
    folder = make_site(sites, "tiny", 21, small_site_params)
    return sites, folder, tmp_path / "artifacts"


def test_plan_until_then_bad_mesh_keeps_good_artifact(capsys, site):
    sites, folder, artifacts = site
    code, out, err = _plan(capsys, "tiny", "--sites-dir", str(sites), "--artifacts", str(artifacts),
                           "--until", "proxy_mesh", "--out", str(folder.parent / "out"))
    assert code == 0, err
    assert "proxy_mesh" in out
    stored = UPath(artifacts) / "proxy_mesh" / "tiny.zarr"
    before = read_bundle(stored)["vertices"].copy()

    code, out, err = _plan(capsys, "tiny", "--sites-dir", str(sites), "--artifacts", str(artifacts),
                           "--until", "proxy_mesh")
    assert code == 0 and "nothing re-materialised" in out

    (folder / "mesh.ply").write_bytes(b"ply\nformat ascii 1.0\nelement vertex 3\nend_header\n1 2\n")
    code, out, err = _plan(capsys, "tiny", "--sites-dir", str(sites), "--artifacts", str(artifacts),
                           "--until", "proxy_mesh")
    assert code != 0
    assert len(err.strip().splitlines()) == 1 and "mesh.ply" in err
    np.testing.assert_array_equal(read_bundle(stored)["vertices"], before)


@pytest.mark.parametrize("toml, needle", [
    ("[viewpoints]\nforward_overlap = -0.1\n", "forward_overlap"),
    ("[safety]\nd_safe = 0\n", "d_safe"),
    ("[viewpoints]\nclasses = ['building', 'roads']\n", "roads"),
    ("[routes]\nspeed_m_s = 5\n", "did you mean [route]"),
    ("[route]\nspeed = 5\n", "speed_m_s"),
])
def test_bad_parameters_are_rejected_before_any_work(capsys, site, toml, needle):
    sites, folder, artifacts = site
    with open(folder / "site.toml", "a") as fh:
        fh.write("\n" + toml)
    code, out, err = _plan(capsys, "tiny", "--sites-dir", str(sites), "--artifacts", str(artifacts))
    assert code != 0 and needle in err and len(err.strip().splitlines()) == 1
    assert not artifacts.exists()


def test_missing_target_and_nan_mesh(capsys, tmp_path, isolated_state):
    code, _, err = _plan(capsys, str(tmp_path / "nope.ply"), "--sites-dir", str(tmp_path))
    assert code != 0 and "nope.ply" in err
    bad = tmp_path / "nan.obj"
    bad.write_text("v 0 0 0\nv 1 0 0\nv nan 1 0\nf 1 2 3\n")
    code, _, err = _plan(capsys, str(bad), "--sites-dir", str(tmp_path))
    assert code != 0 and ("NaN" in err or "nan" in err)


def test_synth_writes_a_style_and_says_what_it_made(capsys, tmp_path):
    from semplan_ops.core.params import PlanParams

    assert main(["synth", "--style", "courtyard", "--seed", "1", "--size", "120", "--utm",
                 "--out", str(tmp_path / "yard")]) == 0
    out, _ = capsys.readouterr()
    assert "style courtyard, seed 1" in out and "buildings (" in out
    assert PlanParams.from_toml(tmp_path / "yard" / "site.toml").site.crs.startswith("EPSG:326")
    assert (tmp_path / "yard" / "mesh.ply").stat().st_size > 0
    assert main(["synth", "--style", "campus", "--seed", "1", "--size", "60", "--out", str(tmp_path / "c")]) == 2
    _, err = capsys.readouterr()
    assert "campus site" in err and "size_m" in err
    with pytest.raises(SystemExit):
        main(["synth", "--style", "igloo", "--seed", "1", "--out", str(tmp_path / "x")])
