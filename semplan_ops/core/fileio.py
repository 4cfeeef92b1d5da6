"""Atomic file writes on the local file system: the one place that writes a temporary file beside the
target and moves it into place with os.replace, so a reader sees the old file or the new one, never half.

Temporaries are named `.<name>.<random>.tmp` in the target's folder; a write removes those of the same
target older than `STALE_TMP_S` (left by a killed process).
"""

from __future__ import annotations

import os
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO

import tomli_w

#: Temporaries older than this (s) beside a target are left-overs of killed writes and are removed.
STALE_TMP_S = 3600.0


def sweep_stale_temporaries(path: str | Path, older_than_s: float = STALE_TMP_S) -> int:
    """Remove `.<name>.*.tmp` files beside `path` older than older_than_s seconds; returns how many."""
    path = Path(path)
    removed = 0
    if not path.parent.is_dir():
        return 0
    now = time.time()
    for old in path.parent.glob(f".{path.name}.*.tmp"):
        try:
            if old.is_file() and now - old.stat().st_mtime > older_than_s:
                old.unlink()
                removed += 1
        except OSError:  # another writer removed or replaced it meanwhile
            pass
    return removed


def atomic_write(path: str | Path, writer: Callable[[BinaryIO], object]) -> Path:
    """Write `path` atomically: writer(fh) fills a binary temp file in the same folder, which then
    replaces `path` (os.replace). The folder is created if missing; the file gets mode 0644; on any
    error the temporary is removed and `path` is left as it was. Returns `path`."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    sweep_stale_temporaries(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            writer(fh)
        os.chmod(tmp, 0o644)  # mkstemp creates 0600; artifacts are meant to be shared
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """`atomic_write` of a bytes object."""
    return atomic_write(path, lambda fh: fh.write(data))


def atomic_write_text(path: str | Path, text: str, encoding: str = "utf-8") -> Path:
    """`atomic_write` of a str, encoded (UTF-8 by default)."""
    return atomic_write_bytes(path, text.encode(encoding))


def write_site_toml(path: str | Path, site: dict, comment: str = "") -> Path:
    """Write a `site.toml` holding the `[site]` table `site` (atomic); `comment` becomes a leading # line."""
    text = (f"# {comment}\n" if comment else "") + tomli_w.dumps({"site": site})
    return atomic_write_text(path, text)
