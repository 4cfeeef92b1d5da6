"""Value types that assets return and the IO manager stores, and their content hashes (data versions)."""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd


@dataclass
class ArrayBundle:
    """Named numpy arrays, optional named tables and JSON attributes; stored as one Zarr group
    (tables as `<name>.parquet` files inside the group's folder)."""

    arrays: dict[str, np.ndarray]
    attrs: dict[str, Any] = field(default_factory=dict)
    tables: dict[str, pd.DataFrame] = field(default_factory=dict)

    def __getitem__(self, key: str) -> np.ndarray:
        return self.arrays[key]

    def get(self, key: str, default=None):
        return self.arrays.get(key, default)


@dataclass
class FileBundle:
    """Named files (name -> bytes) plus JSON attributes; stored as one folder."""

    files: dict[str, bytes]
    attrs: dict[str, Any] = field(default_factory=dict)


def content_version(obj: Any) -> str:
    """A data version hashed from an artifact's content (16 hex chars).

    Identical output gives the identical version, so an upstream rerun that reproduces its output
    leaves its children fresh.
    """
    h = hashlib.sha256()
    _feed(h, obj)
    return h.hexdigest()[:16]


def _feed(h, obj: Any) -> None:
    if isinstance(obj, pd.DataFrame):
        h.update(json.dumps([list(map(str, obj.columns)), [str(t) for t in obj.dtypes]]).encode())
        for col in obj.columns:
            values = obj[col]
            if values.dtype == object:
                for v in values:
                    _feed(h, v)
            else:
                h.update(np.ascontiguousarray(values.to_numpy()).tobytes())
    elif isinstance(obj, ArrayBundle):
        for key in sorted(obj.arrays):
            arr = np.ascontiguousarray(obj.arrays[key])
            h.update(f"{key}:{arr.dtype}:{arr.shape}".encode())
            h.update(arr.tobytes())
        h.update(json.dumps(obj.attrs, sort_keys=True, default=str).encode())
        for name in sorted(obj.tables):
            h.update(name.encode())
            _feed(h, obj.tables[name])
    elif isinstance(obj, FileBundle):
        for name in sorted(obj.files):
            h.update(name.encode())
            h.update(obj.files[name])
    elif isinstance(obj, np.ndarray):
        h.update(f"{obj.dtype}:{obj.shape}".encode())
        h.update(np.ascontiguousarray(obj).tobytes())
    elif isinstance(obj, (bytes, bytearray)):
        h.update(bytes(obj))
    elif isinstance(obj, (list, tuple)):
        h.update(b"[")
        for v in obj:
            _feed(h, v)
        h.update(b"]")
    elif isinstance(obj, dict):
        h.update(json.dumps(obj, sort_keys=True, default=str).encode())
    else:
        h.update(repr(obj).encode())
