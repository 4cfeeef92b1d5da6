"""Writes the output folder contract (DESIGN.md "Output folder") from the stored artifacts.

Everything is written in the input mesh's frame (local + origin). Files are written to a temporary
name and renamed, so an export that fails part-way leaves earlier good files in place.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
from upath import UPath

from semplan_dag.convert import bundle_to_mesh
from semplan_dag.io_manager import load_artifact, parquet_bytes
from semplan_ops.route.sorties import ROUTE_COLUMNS as ROUTE_OUTPUT_COLUMNS
from semplan_ops.viewpoints.strips import VIEWPOINT_OUTPUT_COLUMNS
from semplan_dag.sites import SiteInputs
from semplan_ops.core.fileio import atomic_write_bytes
from semplan_ops.core.mesh_io import write_segmentation_ply
from semplan_ops.mission.buildings_ply import buildings_ply_bytes
from semplan_ops.core.params import CameraParams
from semplan_ops.viewpoints.camera import achieved_gsd_m

VIEWPOINT_COLUMNS = list(VIEWPOINT_OUTPUT_COLUMNS)
ROUTE_COLUMNS = list(ROUTE_OUTPUT_COLUMNS)


def artifact(base: str, asset: str, site: str):
    """The stored value of an asset partition, or None when it has not been materialised."""
    for kind, suffix in (("table", ".parquet"), ("bundle", ".zarr"), ("json", ".json"), ("files", ".files")):
        path = UPath(base) / asset / f"{site}{suffix}"
        if path.exists():
            return load_artifact(path, kind)
    return None


def to_input_frame(df: pd.DataFrame, origin: np.ndarray, columns=(("x", "y", "z"), ("target_x", "target_y", "target_z"))):
    df = df.copy()
    for triple in columns:
        if all(c in df for c in triple):
            for c, o in zip(triple, origin):
                df[c] = df[c].astype(np.float64) + float(o)
    return df


def export_site(base: str, site: SiteInputs, out: Path, camera: CameraParams) -> list[str]:
    """Write every available contract file for a site into `out`; returns the file names written.
    camera: the site's [camera] (the achieved GSD of each photo)."""
    out.mkdir(parents=True, exist_ok=True)
    written: list[str] = []
    mesh_bundle = artifact(base, "proxy_mesh", site.name)
    if mesh_bundle is None:
        return written
    mesh = bundle_to_mesh(mesh_bundle)
    segmented = artifact(base, "segmented_mesh", site.name)
    if segmented is not None:
        write_segmentation_ply(out / "segmentation.ply", mesh, segmented["face_labels"])
        written.append("segmentation.ply")
    buildings = artifact(base, "building_polygons", site.name)
    if buildings is not None:
        polygons = [np.asarray(np.stack(v), dtype=np.float64) for v in buildings["vertices"]]
        atomic_write_bytes(out / "buildings.ply", buildings_ply_bytes(polygons, buildings["building_id"].to_numpy(), mesh.origin))
        written.append("buildings.ply")
    route = artifact(base, "aco_route", site.name)
    closure = artifact(base, "coverage_closure", site.name)
    views = closure.tables["views"] if closure is not None else None
    if route is not None and views is not None:
        photos = views[views["view_id"].isin(route["view_id"])].copy()
        photos["gsd_m"] = achieved_gsd_m(photos, camera)
        # how each photo is finally taken is decided with the route (a strip on the move or a stop)
        taken = route[route["view_id"] >= 0].set_index("view_id")
        photos["capture"] = (photos["view_id"].map(taken["capture"]).fillna("stop") if "capture" in taken
                             else "stop")
        atomic_write_bytes(out / "viewpoints.parquet", parquet_bytes(to_input_frame(photos, mesh.origin)[VIEWPOINT_COLUMNS]))
        atomic_write_bytes(out / "route.parquet", parquet_bytes(to_input_frame(route, mesh.origin)[ROUTE_COLUMNS]))
        written += ["viewpoints.parquet", "route.parquet"]
    missions = artifact(base, "flight_mission", site.name)
    if missions is not None:
        # a re-plan with fewer sorties or file parts must not leave the old ones beside the new set
        for old in out.glob("mission*.*"):
            if old.name not in missions.files:
                old.unlink()
    for asset in ("flight_mission", "plan_report"):
        bundle = artifact(base, asset, site.name)
        if bundle is not None and hasattr(bundle, "files"):
            for name, data in bundle.files.items():
                atomic_write_bytes(out / name, data)
                written.append(name)
    return written


def summary_lines(base: str, site: SiteInputs, written: list[str], out: Path) -> list[str]:
    """The plan summary printed at the end of `semplan plan`."""
    lines = []
    report_path = out / "report.json"
    if report_path.exists():
        report = json.loads(report_path.read_text())
        lines.append(f"  images {report['n_images']}  energy {report['energy_wh']:.1f} Wh "
                     f"({report['battery_pct']:.0f} % battery)  sorties {report['n_sorties']}  "
                     f"path {report['path_length_m']:.0f} m  min clearance {report['min_clearance_m']:.1f} m")
        for line in report.get("comparison_lines", []):
            lines.append(f"  {line}")
        for line in report.get("plan_lines", []):
            lines.append(f"  {line}")
    missions = [w for w in written if w.startswith("mission")]
    others = [w for w in written if not w.startswith("mission")]
    if missions:
        others.append(f"{len(missions)} mission files ({', '.join(sorted(missions)[:3])}{', ...' if len(missions) > 3 else ''})")
    lines.append(f"  wrote: {', '.join(others) if others else '(nothing yet)'}")
    return lines
