"""A quick up-to-date test for `semplan plan`, taken before the asset definitions are imported.

After a full plan of a site succeeds, the CLI records a stamp in the Dagster instance's key-value store:
a hash of everything the plan was resolved from — the site's source versions (mesh bytes, every
parameter section) and file paths, the source code of semplan_ops and semplan_dag, the artifact
store, the SEMPLAN_* settings (model training) and the training files. When the next plan finds the same
stamp, Dagster's own staleness resolution would find nothing stale or missing either, so the CLI skips
importing the asset graph (the heaviest fixed cost of a no-change plan) and goes straight to the export.
Any difference — an edited parameter, mesh or source file — takes the full path.
"""

from __future__ import annotations

import hashlib
import importlib.util
import json
import os
from pathlib import Path

import dagster as dg

from semplan_dag.sites import SiteInputs, site_versions

PACKAGES = ("semplan_ops", "semplan_dag")


def _key(site: str) -> str:
    return f"semplan/plan_stamp/{site}"


def source_tree_hash() -> str:
    """sha256 (16 hex) of every .py file of semplan_ops and semplan_dag (paths and bytes)."""
    h = hashlib.sha256()
    for package in PACKAGES:
        root = Path(importlib.util.find_spec(package).origin).parent
        for path in sorted(root.rglob("*.py")):
            h.update(str(path.relative_to(root)).encode())
            h.update(path.read_bytes())
    return h.hexdigest()[:16]


def _training_files() -> list:
    folder = os.environ.get("SEMPLAN_TRAINING_DIR", "")
    if not folder or not Path(folder).is_dir():
        return []
    return [(p.name, p.stat().st_size, p.stat().st_mtime_ns) for p in sorted(Path(folder).glob("*.ply"))]


def plan_stamp(site: SiteInputs, artifacts: str, sites_dir: str) -> str:
    """The stamp of a full plan of `site` into `artifacts` with the code and settings of this process."""
    blob = {"versions": site_versions(site), "paths": site.paths(), "code": source_tree_hash(),
            "artifacts": str(Path(artifacts).resolve()), "sites_dir": str(Path(sites_dir).resolve()),
            "env": sorted((k, v) for k, v in os.environ.items() if k.startswith("SEMPLAN_")),
            "training_files": _training_files()}
    return hashlib.sha256(json.dumps(blob, sort_keys=True, default=str).encode()).hexdigest()[:32]


def is_up_to_date(instance: dg.DagsterInstance, site: SiteInputs, stamp: str) -> bool:
    return instance.run_storage.get_cursor_values({_key(site.name)}).get(_key(site.name)) == stamp


def record_plan(instance: dg.DagsterInstance, site: SiteInputs, stamp: str | None) -> None:
    """Record (or, with None, forget) the stamp of the site's last successful full plan."""
    instance.run_storage.set_cursor_values({_key(site.name): stamp or ""})
