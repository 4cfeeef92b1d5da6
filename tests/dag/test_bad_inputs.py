"""Bad inputs are refused by `semplan plan` before any planning work: one line on stderr, a non-zero
exit, and no artifact, output folder or Dagster run created. The mesh, the parameters and the output
folder are read first (the mesh reader's own checks are tested in tests/ops/test_mesh_io.py; here the
end-to-end behaviour of the command)."""

from __future__ import annotations

import contextlib
import os
import shutil
import subprocess

import numpy as np
import pytest
import trimesh

from semplan_dag.cli import main


@pytest.fixture()
def workspace(tmp_path, isolated_state, monkeypatch):
    """An empty sites folder, an artifact store path and an output path that do not exist yet."""
    monkeypatch.chdir(tmp_path)
    instance, _ = isolated_state
    return tmp_path, instance


def _grid(n: int = 12) -> trimesh.Trimesh:
    """A 55 m x 55 m terrain of 2 (n-1)^2 triangles with a gentle wave (large enough to plan)."""
    xs, ys = (a.ravel() for a in np.meshgrid(np.arange(n), np.arange(n)))
    i = (np.arange(n - 1)[:, None] * n + np.arange(n - 1)[None]).ravel()
    faces = np.r_[np.c_[i, i + 1, i + n], np.c_[i + 1, i + n + 1, i + n]]
    return trimesh.Trimesh(np.c_[xs * 5.0, ys * 5.0, np.sin(xs) * 0.3], faces, process=False)


def _as_bytes(data) -> bytes:
    return data.encode() if isinstance(data, str) else data


GEOREF = "[site]\norigin_lat = 60.17\norigin_lon = 24.94\norigin_alt = 10.0\n"


def _site(root, mesh_name: str, mesh_bytes: bytes, toml: bytes | str = GEOREF):
    folder = root / "site"
    folder.mkdir(exist_ok=True)
    (folder / mesh_name).write_bytes(mesh_bytes)
    (folder / "site.toml").write_bytes(toml.encode() if isinstance(toml, str) else toml)
    return folder / mesh_name


def _refused(capsys, root, instance, target, *extra):
    artifacts, out = root / "artifacts", root / "out"
    code = main(["plan", str(target), "--sites-dir", str(root / "sites"), "--artifacts", str(artifacts),
                 "--out", str(out), *extra])
    _, err = capsys.readouterr()
    assert code != 0
    assert len(err.strip().splitlines()) == 1, err
    assert not artifacts.exists() and not out.exists()
    assert not instance.get_runs(), "a run was started"
    return err


def _good_ply() -> bytes:
    return _as_bytes(_grid().export(file_type="ply", encoding="ascii"))


def test_site_toml_not_utf8(capsys, workspace):
    root, instance = workspace
    mesh = _site(root, "mesh.ply", _good_ply(), GEOREF.encode("utf-16"))
    err = _refused(capsys, root, instance, mesh)
    assert "site.toml" in err and "TOML" in err


def test_origin_lat_out_of_range(capsys, workspace):
    root, instance = workspace
    mesh = _site(root, "mesh.ply", _good_ply(), GEOREF.replace("60.17", "95"))
    err = _refused(capsys, root, instance, mesh)
    assert "origin_lat = 95" in err


def test_unknown_crs(capsys, workspace):
    root, instance = workspace
    mesh = _site(root, "mesh.ply", _good_ply(), '[site]\ncrs = "EPSG:999999"\n')
    err = _refused(capsys, root, instance, mesh)
    assert "EPSG:999999" in err


@contextlib.contextmanager
def _read_only(folder):
    """A folder nobody (root included) can create files in: immutable for root, mode 555 otherwise."""
    if os.geteuid() == 0:
        if shutil.which("chattr") is None or subprocess.run(["chattr", "+i", str(folder)]).returncode:
            pytest.skip("running as root without chattr: cannot make a read-only folder")
        try:
            yield
        finally:
            subprocess.run(["chattr", "-i", str(folder)], check=True)
    else:
        folder.chmod(0o555)
        try:
            yield
        finally:
            folder.chmod(0o755)


def test_read_only_output_folder(capsys, workspace):
    root, instance = workspace
    mesh = _site(root, "mesh.ply", _good_ply())
    locked = root / "locked"
    locked.mkdir()
    with _read_only(locked):
        code = main(["plan", str(mesh), "--artifacts", str(root / "artifacts"), "--out", str(locked / "out")])
        _, err = capsys.readouterr()
    assert code != 0 and len(err.strip().splitlines()) == 1 and "not writable" in err, err
    assert not (root / "artifacts").exists() and not instance.get_runs()


def _ascii_ply_cut() -> bytes:
    lines = _good_ply().decode().splitlines()
    return ("\n".join(lines[:-20]) + "\n").encode()


def _binary_ply_cut() -> bytes:
    data = _as_bytes(_grid().export(file_type="ply", encoding="binary"))
    return data[: len(data) - 13 * 5 - 2]  # 13-byte face records: the last 6 are cut


def _obj_cut() -> bytes:
    text = _grid().export(file_type="obj").rstrip("\n")
    return text[: text.rindex(" ")].encode()


def _obj_missing_vertex() -> bytes:
    g = _grid()
    return (g.export(file_type="obj") + f"f 1 2 {len(g.vertices) + 5}\n").encode()


def _two_triangles() -> bytes:
    return _as_bytes(trimesh.Trimesh([[0, 0, 0], [50, 0, 0], [50, 50, 0], [0, 50, 0]], [[0, 1, 2], [0, 2, 3]],
                                     process=False).export(file_type="ply", encoding="ascii"))


@pytest.mark.parametrize("name, make, needle", [
    ("mesh.ply", _ascii_ply_cut, "declares"),
    ("mesh.ply", _binary_ply_cut, "declares"),
    ("mesh.obj", _obj_cut, "a face needs 3"),
    ("mesh.obj", _obj_missing_vertex, "references vertex"),
    ("mesh.ply", _two_triangles, "min_faces"),
], ids=["truncated-ascii-ply", "truncated-binary-ply", "truncated-obj", "missing-vertex", "two-triangles"])
def test_bad_mesh_is_refused_before_planning(capsys, workspace, name, make, needle):
    root, instance = workspace
    mesh = _site(root, name, make())
    err = _refused(capsys, root, instance, mesh)
    assert name in err and needle in err, err
