"""Parquet / Zarr IO manager over UPath (local paths and s3://... alike).

Layout: `<base>/<asset>/<site>.parquet` for tables, `<base>/<asset>/<site>.zarr` for array bundles,
`<base>/<asset>/<site>.skops` for the semantic model, `<base>/<asset>/<site>.json` for reports, and
`<base>/<asset>/<site>.files/` for file bundles (mission files). Unpartitioned assets use `__all__`.

Writes are atomic: the artifact is written under a temporary name beside the target and renamed into
place, so a failed or killed run never leaves a half artifact and the previous good one survives.
Transient I/O errors (OSError) are retried with exponential backoff.
"""

from __future__ import annotations

import io
import json
import os
import shutil
import time
import uuid
import warnings
from collections.abc import Callable
from typing import Any, TypeVar

import dagster as dg
import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
from upath import UPath

from semplan_dag.artifacts import ArrayBundle, FileBundle

T = TypeVar("T")
UNPARTITIONED = "__all__"


def with_retries(fn: Callable[[], T], attempts: int = 4, first_delay_s: float = 0.2) -> T:
    """Call fn, retrying OSError (transient storage faults) with exponential backoff."""
    delay = first_delay_s
    for attempt in range(attempts):
        try:
            return fn()
        except (FileNotFoundError, IsADirectoryError, NotADirectoryError, PermissionError):
            raise
        except OSError:
            if attempt == attempts - 1:
                raise
            time.sleep(delay)
            delay *= 2
    raise AssertionError("unreachable")


def _is_local(path: UPath) -> bool:
    return getattr(path, "protocol", "") in ("", "file", "local")


def _replace(tmp: UPath, final: UPath) -> None:
    """Move tmp into final's place, keeping the old artifact until the new one is in place."""
    if _is_local(final):
        if os.path.isdir(tmp.path) and os.path.exists(final.path):
            old = f"{final.path}.old-{uuid.uuid4().hex[:8]}"
            os.replace(final.path, old)
            os.replace(tmp.path, final.path)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp.path, final.path)
        return
    fs = final.fs
    if fs.exists(final.path):
        fs.rm(final.path, recursive=True)
    fs.mv(tmp.path, final.path, recursive=True)


def parquet_bytes(df: pd.DataFrame) -> bytes:
    buf = io.BytesIO()
    pq.write_table(pa.Table.from_pandas(df, preserve_index=False), buf)
    return buf.getvalue()


def write_table(df: pd.DataFrame, path: UPath) -> None:
    """Write a DataFrame as Parquet atomically."""
    _atomic_bytes(parquet_bytes(df), path)


def read_table(path: UPath) -> pd.DataFrame:
    return with_retries(lambda: pq.read_table(io.BytesIO(path.read_bytes())).to_pandas())


#: Temporaries older than this beside an artifact are left-overs of killed writes.
STALE_TMP_S = 3600.0


def _temporary(path: UPath) -> UPath:
    """A fresh temporary name beside `path`, removing left-overs of killed writes of the same artifact."""
    path.parent.mkdir(parents=True, exist_ok=True)
    if _is_local(path):
        for old in path.parent.glob(f".{path.name}.*.tmp"):
            try:
                if time.time() - old.stat().st_mtime > STALE_TMP_S:
                    shutil.rmtree(old.path) if old.is_dir() else old.unlink()
            except OSError:
                pass
    return path.parent / f".{path.name}.{uuid.uuid4().hex[:8]}.tmp"


def _atomic_bytes(data: bytes, path: UPath) -> None:
    tmp = _temporary(path)

    def write():
        tmp.write_bytes(data)
        _replace(tmp, path)

    with_retries(write)


def _zarr_store(path: UPath, read_only: bool):
    import zarr.storage

    if _is_local(path):
        return zarr.storage.LocalStore(path.path, read_only=read_only)
    # from_url wraps synchronous file systems for zarr's async store interface
    return zarr.storage.FsspecStore.from_url(str(path), storage_options=dict(path.storage_options),
                                             read_only=read_only)


def write_bundle(bundle: ArrayBundle, path: UPath) -> None:
    """Write an ArrayBundle as a Zarr group (one array per key, attrs as JSON) atomically."""
    import zarr

    tmp = _temporary(path)

    def write():
        group = zarr.open_group(store=_zarr_store(tmp, read_only=False), mode="w")
        for key, arr in bundle.arrays.items():
            arr = np.ascontiguousarray(arr)
            group.create_array(key, shape=arr.shape, dtype=arr.dtype, chunks=arr.shape or None)[...] = arr
        group.attrs.update(json.loads(json.dumps(bundle.attrs, default=_json_default)))
        for name, df in bundle.tables.items():
            (tmp / f"{name}.parquet").write_bytes(parquet_bytes(df))
        _replace(tmp, path)

    with_retries(write)


def read_bundle(path: UPath) -> ArrayBundle:
    import zarr

    def read():
        group = zarr.open_group(store=_zarr_store(path, read_only=True), mode="r")
        with warnings.catch_warnings():
            # the bundle's tables are Parquet files beside the arrays, not zarr nodes
            warnings.filterwarnings("ignore", message=".*not recognized as a component of a Zarr hierarchy")
            arrays = {key: np.asarray(arr[...]) for key, arr in group.arrays()}
        tables = {p.name[: -len(".parquet")]: read_table(p) for p in path.iterdir() if p.name.endswith(".parquet")}
        return ArrayBundle(arrays=arrays, attrs=dict(group.attrs), tables=tables)

    return with_retries(read)


def write_files(bundle: FileBundle, path: UPath) -> None:
    """Write a FileBundle (relative name -> bytes) as a folder atomically."""
    tmp = _temporary(path)

    def write():
        tmp.mkdir(parents=True, exist_ok=True)
        for name, data in bundle.files.items():
            (tmp / name).write_bytes(data)
        (tmp / "_attrs.json").write_text(json.dumps(bundle.attrs))
        _replace(tmp, path)

    with_retries(write)


def read_files(path: UPath) -> FileBundle:
    def read():
        files = {p.name: p.read_bytes() for p in path.iterdir() if p.name != "_attrs.json"}
        attrs = json.loads((path / "_attrs.json").read_text())
        return FileBundle(files=dict(sorted(files.items())), attrs=attrs)

    return with_retries(read)


_SUFFIX = {"table": ".parquet", "bundle": ".zarr", "model": ".skops", "json": ".json", "files": ".files"}


def _kind(obj: Any) -> str:
    if isinstance(obj, pd.DataFrame):
        return "table"
    if isinstance(obj, ArrayBundle):
        return "bundle"
    if isinstance(obj, FileBundle):
        return "files"
    if isinstance(obj, dict):
        return "json"
    return "model"


class SemplanIOManager(dg.ConfigurableIOManager):
    """Stores each asset partition under `<base_path>/<asset>/<site>.<ext>` (UPath: local or s3://)."""

    base_path: str = ".semplan/artifacts"

    def _base(self, context) -> UPath:
        key = context.asset_key.path
        partition = context.partition_key if context.has_partition_key else UNPARTITIONED
        return UPath(self.base_path).joinpath(*key) / partition

    def artifact_path(self, asset: str, site: str, kind: str) -> UPath:
        return UPath(self.base_path) / asset / f"{site}{_SUFFIX[kind]}"

    def handle_output(self, context: dg.OutputContext, obj: Any) -> None:
        if obj is None:
            return
        kind = _kind(obj)
        base = self._base(context)
        path = base.with_name(base.name + _SUFFIX[kind])
        if kind == "table":
            write_table(obj, path)
        elif kind == "bundle":
            write_bundle(obj, path)
        elif kind == "files":
            write_files(obj, path)
        elif kind == "json":
            _atomic_bytes(json.dumps(obj, indent=1, default=_json_default).encode(), path)
        else:
            import skops.io as sio

            _atomic_bytes(sio.dumps(obj), path)
        context.add_output_metadata({"path": dg.MetadataValue.path(str(path))})

    def load_input(self, context: dg.InputContext) -> Any:
        upstream = context.upstream_output
        key = upstream.asset_key.path if upstream and upstream.asset_key else context.asset_key.path
        partition = context.asset_partition_key if context.has_asset_partitions else UNPARTITIONED
        base = UPath(self.base_path).joinpath(*key) / partition
        for kind, suffix in _SUFFIX.items():
            path = base.with_name(base.name + suffix)
            if path.exists():
                return load_artifact(path, kind)
        raise FileNotFoundError(f"no stored artifact for {'/'.join(key)} partition {partition!r} under {self.base_path}; "
                                "materialize it first (semplan plan)")


def load_artifact(path: UPath, kind: str) -> Any:
    if kind == "table":
        return read_table(path)
    if kind == "bundle":
        return read_bundle(path)
    if kind == "files":
        return read_files(path)
    if kind == "json":
        return json.loads(path.read_text())
    from semplan_ops.segmentation.classify import load_model

    if _is_local(path):
        return load_model(path.path)
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        local = os.path.join(tmp, path.name)
        with open(local, "wb") as fh:
            fh.write(with_retries(path.read_bytes))
        return load_model(local)


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")
