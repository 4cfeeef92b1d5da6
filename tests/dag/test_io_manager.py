"""The Parquet/Zarr IO manager: round trips, atomic replacement, fsspec (non-local) storage, retries."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from upath import UPath

from semplan_dag.artifacts import ArrayBundle, FileBundle, content_version
from semplan_dag.io_manager import read_bundle, read_files, read_table, with_retries, write_bundle, write_files, write_table


def _bundle(seed=0):
    rng = np.random.default_rng(seed)
    return ArrayBundle(arrays={"vertices": rng.normal(size=(10, 3)), "faces": np.arange(12).reshape(4, 3)},
                       attrs={"cell_size": 1.0}, tables={"segments": pd.DataFrame({"a": [1, 2], "b": [0.5, 1.5]})})


@pytest.mark.parametrize("base", ["local", "memory"])
def test_round_trips(tmp_path, base):
    root = UPath(tmp_path) if base == "local" else UPath("memory://semplan-test")
    df = pd.DataFrame({"x": np.arange(5.0), "name": list("abcde"), "v": [[1.0, 2.0]] * 5})
    write_table(df, root / "t" / "s.parquet")
    back = read_table(root / "t" / "s.parquet")
    assert back["x"].tolist() == df["x"].tolist() and back["name"].tolist() == list("abcde")
    bundle = _bundle()
    write_bundle(bundle, root / "b" / "s.zarr")
    got = read_bundle(root / "b" / "s.zarr")
    np.testing.assert_array_equal(got["vertices"], bundle["vertices"])
    assert got.attrs["cell_size"] == 1.0 and got.tables["segments"]["b"].tolist() == [0.5, 1.5]
    files = FileBundle(files={"mission.plan": b"{}", "mission.waypoints": b"QGC WPL 110\n"}, attrs={"n": 2})
    write_files(files, root / "f" / "s.files")
    assert read_files(root / "f" / "s.files").files == files.files


def test_replacing_a_bundle_is_atomic_and_keeps_old_until_done(tmp_path, monkeypatch):
    path = UPath(tmp_path) / "b" / "s.zarr"
    write_bundle(_bundle(0), path)
    good = read_bundle(path)["vertices"].copy()

    class Boom(Exception):
        pass

    import semplan_dag.io_manager as iom

    def failing_replace(tmp, final):
        raise Boom("killed mid-write")

    monkeypatch.setattr(iom, "_replace", failing_replace)
    with pytest.raises(Boom):
        write_bundle(_bundle(1), path)
    np.testing.assert_array_equal(read_bundle(path)["vertices"], good)
    monkeypatch.undo()
    write_bundle(_bundle(1), path)
    assert not np.array_equal(read_bundle(path)["vertices"], good)
    leftovers = [p.name for p in (UPath(tmp_path) / "b").iterdir() if p.name != "s.zarr"]
    assert all(name.endswith(".tmp") for name in leftovers)


def test_retries_transient_errors_then_succeeds():
    calls = []

    def flaky():
        calls.append(1)
        if len(calls) < 3:
            raise OSError("connection reset")
        return 42

    assert with_retries(flaky, first_delay_s=0.001) == 42 and len(calls) == 3
    with pytest.raises(FileNotFoundError):
        with_retries(lambda: (_ for _ in ()).throw(FileNotFoundError("gone")), first_delay_s=0.001)


def test_content_version_is_content_based():
    a, b = _bundle(0), _bundle(0)
    assert content_version(a) == content_version(b)
    b.arrays["vertices"][0, 0] += 1e-9
    assert content_version(a) != content_version(b)
    df = pd.DataFrame({"x": [1.0, 2.0]})
    assert content_version(df) == content_version(df.copy())
    assert content_version(df) != content_version(df.rename(columns={"x": "y"}))
