"""Writes the output folder contract (DESIGN.md "Output folder") from the stored artifacts.

Everything is written in the input mesh's frame (local + origin). Files are written to a temporary
name and renamed, so an export that fails part-way leaves earlier good files in place.

The files come in groups, each made from a few artifacts (`GROUPS`). Given the record of the folder's
last export (`Export.record`, kept by the CLI in the Dagster instance: `uptodate.recorded_export`), a
group is re-written only when one of its artifacts was stored again since, the code or the camera
changed, or one of its files is missing or was changed in the folder; a plan with nothing changed
writes nothing, reads no artifact and imports none of the writers.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

from semplan_ops.core.params import CameraParams, values_fingerprint
from semplan_ops.route.rows import ROUTE_COLUMNS as ROUTE_OUTPUT_COLUMNS
from semplan_ops.viewpoints.columns import VIEWPOINT_OUTPUT_COLUMNS

VIEWPOINT_COLUMNS = list(VIEWPOINT_OUTPUT_COLUMNS)
ROUTE_COLUMNS = list(ROUTE_OUTPUT_COLUMNS)

#: Stored artifact kinds and their suffixes, in the order `artifact` looks for them.
_KINDS = (("table", ".parquet"), ("bundle", ".zarr"), ("json", ".json"), ("files", ".files"))
#: Each group of output files -> the artifacts it is made from (all must be stored), in write order.
GROUPS = {
    "segmentation": ("proxy_mesh", "segmented_mesh"),
    "buildings": ("proxy_mesh", "building_polygons"),
    "route": ("proxy_mesh", "aco_route", "coverage_closure"),
    "flight_mission": ("flight_mission",),
    "plan_report": ("plan_report",),
}


def _artifact_path(base: str, asset: str, site: str):
    """(UPath, kind) of the stored value of an asset partition, or None when it has not been materialised."""
    from upath import UPath

    for kind, suffix in _KINDS:
        path = UPath(base) / asset / f"{site}{suffix}"
        if path.exists():
            return path, kind
    return None


def artifact(base: str, asset: str, site: str):
    """The stored value of an asset partition, or None when it has not been materialised."""
    from semplan_dag.io_manager import load_artifact

    found = _artifact_path(base, asset, site)
    return load_artifact(*found) if found else None


def _stored_stamp(path) -> list | None:
    """[inode, mtime ns, size] of a local artifact (file or folder): every store writes a new one under a
    temporary name and renames it into place, so a new stamp means it was stored again. None for a
    remote store (no stamp: always exported)."""
    if getattr(path, "protocol", "") not in ("", "file", "local"):
        return None
    st = os.stat(path.path)
    return [st.st_ino, st.st_mtime_ns, st.st_size]


def _file_stamp(path: Path) -> list | None:
    """[size, mtime ns] of an output file, None when it is missing."""
    try:
        st = path.stat()
    except FileNotFoundError:
        return None
    return [st.st_size, st.st_mtime_ns]


def _source_of(base: str, site: str, group: str, code: str, camera: CameraParams) -> list | None:
    """What a group's files are made from: the export code, the camera (route group: the photos' GSD) and
    the stamp of each artifact; None when one of them is not stored or has no stamp."""
    stamps = []
    for asset in GROUPS[group]:
        found = _artifact_path(base, asset, site)
        stamp = _stored_stamp(found[0]) if found else None
        if stamp is None:
            return None
        stamps.append(stamp)
    return [code, values_fingerprint(camera.to_dict()) if group == "route" else "", stamps]


@dataclass
class Export:
    """One export into an output folder: the files written now, those left as they were (their group was
    current), and the record to keep for the next export (group -> {"from": what it was made from,
    "files": name -> [size, mtime ns]})."""

    written: list[str] = field(default_factory=list)
    kept: list[str] = field(default_factory=list)
    record: dict = field(default_factory=dict)

    @property
    def files(self) -> list[str]:
        """Every contract file the folder holds for this plan (written or kept)."""
        return self.written + self.kept


def export_site(base: str, site, out: Path, camera: CameraParams, previous: dict | None = None) -> Export:
    """Write every available contract file for a site (a SiteInputs) into `out`. camera: the site's
    [camera] (the achieved GSD of each photo). previous: the `Export.record` of the last export into
    `out` (None: write everything); a group made from the same stored artifacts, with its files as
    they were written, is not written again."""
    from semplan_dag.worker import source_tree_hash

    out.mkdir(parents=True, exist_ok=True)
    previous = previous or {}
    code = source_tree_hash()
    done = Export()
    mesh = None
    for group in GROUPS:
        source = _source_of(base, site.name, group, code, camera)
        before = previous.get(group, {})
        if source is not None and before.get("from") == source and before.get("files") and all(
                _file_stamp(out / name) == stamp for name, stamp in before["files"].items()):
            done.kept += list(before["files"])
            done.record[group] = before
            continue
        if group in ("segmentation", "buildings", "route"):
            if mesh is None:
                bundle = artifact(base, "proxy_mesh", site.name)
                if bundle is None:
                    # nothing is written without the mesh (its origin places every file)
                    return done
                from semplan_dag.convert import bundle_to_mesh

                mesh = bundle_to_mesh(bundle)
            names = _WRITERS[group](base, site.name, out, mesh, camera)
        else:
            names = _write_bundle(base, site.name, out, group)
        done.written += names
        if source is not None and names:
            done.record[group] = {"from": source, "files": {n: _file_stamp(out / n) for n in names}}
    return done


def _write_segmentation(base: str, site: str, out: Path, mesh, camera: CameraParams) -> list[str]:
    from semplan_ops.core.mesh_io import write_segmentation_ply

    segmented = artifact(base, "segmented_mesh", site)
    if segmented is None:
        return []
    write_segmentation_ply(out / "segmentation.ply", mesh, segmented["face_labels"])
    return ["segmentation.ply"]


def _write_buildings(base: str, site: str, out: Path, mesh, camera: CameraParams) -> list[str]:
    import numpy as np

    from semplan_ops.core.fileio import atomic_write_bytes
    from semplan_ops.mission.buildings_ply import buildings_ply_bytes

    buildings = artifact(base, "building_polygons", site)
    if buildings is None:
        return []
    polygons = [np.asarray(np.stack(v), dtype=np.float64) for v in buildings["vertices"]]
    atomic_write_bytes(out / "buildings.ply",
                       buildings_ply_bytes(polygons, buildings["building_id"].to_numpy(), mesh.origin))
    return ["buildings.ply"]


def to_input_frame(df, origin, columns=(("x", "y", "z"), ("target_x", "target_y", "target_z"))):
    """A copy of a table with each (x, y, z) column triple moved from the local frame to the input frame
    (+ origin (3,), float64)."""
    import numpy as np

    df = df.copy()
    for triple in columns:
        if all(c in df for c in triple):
            for c, o in zip(triple, origin):
                df[c] = df[c].astype(np.float64) + float(o)
    return df


def _write_route(base: str, site: str, out: Path, mesh, camera: CameraParams) -> list[str]:
    from semplan_dag.io_manager import parquet_bytes
    from semplan_ops.core.fileio import atomic_write_bytes
    from semplan_ops.viewpoints.camera import achieved_gsd_m

    route = artifact(base, "aco_route", site)
    closure = artifact(base, "coverage_closure", site)
    views = closure.tables["views"] if closure is not None else None
    if route is None or views is None:
        return []
    photos = views[views["view_id"].isin(route["view_id"])].copy()
    photos["gsd_m"] = achieved_gsd_m(photos, camera)
    # how each photo is finally taken is decided with the route (a strip on the move or a stop)
    taken = route[route["view_id"] >= 0].set_index("view_id")
    photos["capture"] = (photos["view_id"].map(taken["capture"]).fillna("stop") if "capture" in taken
                         else "stop")
    atomic_write_bytes(out / "viewpoints.parquet",
                       parquet_bytes(to_input_frame(photos, mesh.origin)[VIEWPOINT_COLUMNS]))
    atomic_write_bytes(out / "route.parquet", parquet_bytes(to_input_frame(route, mesh.origin)[ROUTE_COLUMNS]))
    return ["viewpoints.parquet", "route.parquet"]


_WRITERS = {"segmentation": _write_segmentation, "buildings": _write_buildings, "route": _write_route}


def _write_bundle(base: str, site: str, out: Path, asset: str) -> list[str]:
    """The files of a file-bundle artifact (flight_mission, plan_report) as they are stored."""
    from semplan_ops.core.fileio import atomic_write_bytes

    bundle = artifact(base, asset, site)
    if bundle is None or not hasattr(bundle, "files"):
        return []
    if asset == "flight_mission":
        # a re-plan with fewer sorties or file parts must not leave the old ones beside the new set
        for old in out.glob("mission*.*"):
            if old.name not in bundle.files:
                old.unlink()
    for name, data in bundle.files.items():
        atomic_write_bytes(out / name, data)
    return list(bundle.files)


def summary_lines(base: str, site, done: Export, out: Path) -> list[str]:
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
    if done.written or not done.kept:
        lines.append(f"  wrote: {_file_list(done.written) if done.written else '(nothing yet)'}")
    if done.kept:
        lines.append(f"  unchanged (not re-written): {_file_list(done.kept)}")
    return lines


def _file_list(names: list[str]) -> str:
    """Names of output files, the mission files counted in one entry."""
    missions = [w for w in names if w.startswith("mission")]
    others = [w for w in names if not w.startswith("mission")]
    if missions:
        others.append(f"{len(missions)} mission files ({', '.join(sorted(missions)[:3])}"
                      f"{', ...' if len(missions) > 3 else ''})")
    return ", ".join(others)
