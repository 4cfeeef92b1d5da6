"""A quick up-to-date test for `semplan plan`, taken before the asset definitions are imported, and
what it tells a re-plan.

After a full plan of a site succeeds, the CLI records the plan's state in the Dagster instance's
key-value store: the site's source versions (mesh and texture bytes, every parameter section) and a hash of the rest
of what the plan was resolved from -- the site's file paths, the source code of semplan_ops and
semplan_dag, the artifact store, the SEMPLAN_* settings (model training) and the training files. When the
next plan finds the same state, Dagster's own staleness resolution would find nothing stale or missing
either, so the CLI skips importing the asset graph (the heaviest fixed cost of a no-change plan) and goes
straight to the export. When only source versions differ (same setup), only what depends on those
sources can be stale (`changed_sources`), so the planner resolves just those assets. Any other
difference -- a source file, the store, the settings -- takes the full path.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import dagster as dg

from semplan_dag.sites import SiteInputs, site_versions
from semplan_dag.worker import WORKER_SETTINGS, source_tree_hash


def _key(site: str) -> str:
    return f"semplan/plan_stamp/{site}"


def _training_files() -> list:
    folder = os.environ.get("SEMPLAN_TRAINING_DIR", "")
    if not folder or not Path(folder).is_dir():
        return []
    return [(p.name, p.stat().st_size, p.stat().st_mtime_ns) for p in sorted(Path(folder).glob("*.ply"))]


def plan_state(site: SiteInputs, artifacts: str, sites_dir: str) -> dict:
    """The state of a full plan of `site` into `artifacts` with the code and settings of this process:
    {"versions": source asset -> data version, "setup": hash (32 hex) of everything else}."""
    blob = {"paths": site.paths(), "code": source_tree_hash(),
            "artifacts": str(Path(artifacts).resolve()), "sites_dir": str(Path(sites_dir).resolve()),
            "env": sorted((k, v) for k, v in os.environ.items() if k.startswith("SEMPLAN_") and k not in WORKER_SETTINGS),
            "training_files": _training_files()}
    setup = hashlib.sha256(json.dumps(blob, sort_keys=True, default=str).encode()).hexdigest()[:32]
    return {"versions": site_versions(site), "setup": setup}


def recorded_state(instance: dg.DagsterInstance, site: SiteInputs) -> dict | None:
    """The state recorded by the site's last successful full plan (None when there is none)."""
    raw = instance.run_storage.get_cursor_values({_key(site.name)}).get(_key(site.name))
    try:
        state = json.loads(raw) if raw else None
    except ValueError:
        return None
    return state if isinstance(state, dict) and {"versions", "setup"} <= state.keys() else None


def is_up_to_date(instance: dg.DagsterInstance, site: SiteInputs, state: dict) -> bool:
    return recorded_state(instance, site) == state


def changed_sources(instance: dg.DagsterInstance, site: SiteInputs, state: dict) -> set[str] | None:
    """Source assets whose data version differs from the site's last successful full plan, when that
    plan had the same setup (code, store, paths, settings); None when unknown (no such plan, or another
    setup), i.e. every asset may be stale."""
    recorded = recorded_state(instance, site)
    if recorded is None or recorded["setup"] != state["setup"]:
        return None
    return {k for k, v in state["versions"].items() if recorded["versions"].get(k) != v}


def record_plan(instance: dg.DagsterInstance, site: SiteInputs, state: dict | None) -> None:
    """Record (or, with None, forget) the state of the site's last successful full plan."""
    instance.run_storage.set_cursor_values({_key(site.name): json.dumps(state, sort_keys=True) if state else ""})


def _export_key(site: SiteInputs, out: Path) -> str:
    folder = hashlib.sha256(str(Path(out).resolve()).encode()).hexdigest()[:16]
    return f"semplan/export/{site.name}/{folder}"


def recorded_export(instance: dg.DagsterInstance, site: SiteInputs, out: Path) -> dict | None:
    """The record of the last export of `site` into the folder `out` (`export.Export.record`), None when
    there is none."""
    raw = instance.run_storage.get_cursor_values({_export_key(site, out)}).get(_export_key(site, out))
    try:
        record = json.loads(raw) if raw else None
    except ValueError:
        return None
    return record if isinstance(record, dict) else None


def record_export(instance: dg.DagsterInstance, site: SiteInputs, out: Path, record: dict) -> None:
    """Keep the record of an export of `site` into `out` for the next one."""
    instance.run_storage.set_cursor_values({_export_key(site, out): json.dumps(record, sort_keys=True)})
