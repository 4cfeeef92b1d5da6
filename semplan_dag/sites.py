"""Where sites live and how their inputs are versioned.

A site is a folder `<sites_dir>/<site>/` holding `mesh.<ext>` (PLY, OBJ, OFF, GLB, GLTF) and an optional
`site.toml`. A site planned from a mesh elsewhere (`semplan plan path/to/mesh.ply`) is registered in
Dagster itself: a `site` dynamic partition, and its mesh and parameter file paths recorded as metadata
of the `site_mesh` observation of that partition (the one registry; no file of our own beside it).
"""

from __future__ import annotations

import hashlib
import json
import re
from dataclasses import dataclass
from pathlib import Path

import dagster as dg

from semplan_ops.core.errors import ParameterError
from semplan_ops.core.labels import PHOTO_CLASSES
from semplan_ops.core.params import SECTIONS, MissionParams, PlanParams, ReportParams, ViewpointParams, values_fingerprint

MESH_SUFFIXES = (".ply", ".obj", ".off", ".glb", ".gltf")
SITE_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")
#: The source asset whose observations carry a site's file paths, and its dynamic partitions' name.
SITE_MESH = "site_mesh"
PARTITIONS = "site"
MESH_PATH, PARAMS_PATH = "mesh_path", "params_path"
#: How many of a partition's newest `site_mesh` observations are searched for its recorded paths.
RECORDS_SCANNED = 50


@dataclass(frozen=True)
class SiteInputs:
    name: str
    mesh: Path
    params_file: Path

    def paths(self) -> dict[str, str]:
        """The metadata recording this site's files on its `site_mesh` observations."""
        return {MESH_PATH: str(Path(self.mesh).resolve()), PARAMS_PATH: str(Path(self.params_file).resolve())}


def find_mesh(folder: Path) -> Path | None:
    """The site's mesh file: `mesh.<ext>` first, else the only mesh-like file in the folder."""
    for suffix in MESH_SUFFIXES:
        candidate = folder / f"mesh{suffix}"
        if candidate.is_file():
            return candidate
    meshes = sorted(p for p in folder.iterdir() if p.suffix.lower() in MESH_SUFFIXES and p.is_file())
    return meshes[0] if len(meshes) == 1 else None


def folder_site(sites_dir: str | Path, name: str) -> SiteInputs | None:
    """The site folder `<sites_dir>/<name>` when it holds a mesh, else None."""
    folder = Path(sites_dir) / name
    if not SITE_NAME.match(name) or not folder.is_dir():
        return None
    mesh = find_mesh(folder)
    return SiteInputs(name, mesh, folder / "site.toml") if mesh is not None else None


def recorded_paths(instance: dg.DagsterInstance, name: str) -> dict[str, str]:
    """The mesh and parameter paths last recorded for a site partition (empty when none)."""
    # the newest observation that records paths (one from the UI's "observe" carries only a data version)
    result = instance.fetch_observations(dg.AssetRecordsFilter(asset_key=dg.AssetKey(SITE_MESH),
                                                               asset_partitions=[name]), limit=RECORDS_SCANNED)
    for record in result.records:
        metadata = record.event_log_entry.asset_observation.metadata
        if MESH_PATH in metadata:
            return {k: metadata[k].value for k in (MESH_PATH, PARAMS_PATH) if k in metadata}
    return {}


def registered_site(instance: dg.DagsterInstance, name: str) -> SiteInputs | None:
    """A site registered in the instance (a partition whose `site_mesh` observation records its files)."""
    paths = recorded_paths(instance, name)
    if MESH_PATH not in paths:
        return None
    return SiteInputs(name, Path(paths[MESH_PATH]), Path(paths[PARAMS_PATH]))


def discover_sites(sites_dir: str | Path, instance: dg.DagsterInstance | None = None) -> dict[str, SiteInputs]:
    """All sites: folders under sites_dir holding a mesh, plus (with an instance) the site partitions
    registered from a mesh elsewhere."""
    found: dict[str, SiteInputs] = {}
    base = Path(sites_dir)
    if base.is_dir():
        for folder in sorted(p for p in base.iterdir() if p.is_dir()):
            site = folder_site(base, folder.name)
            if site is not None:
                found[folder.name] = site
    if instance is not None:
        for name in instance.get_dynamic_partitions(PARTITIONS):
            if name not in found:
                site = registered_site(instance, name)
                if site is not None:
                    found[name] = site
    return found


def file_version(path: Path) -> str:
    """sha256 (16 hex) of a file's bytes; 'missing' when absent."""
    if not path.is_file():
        return "missing"
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()[:16]


#: How much of a PLY header is read for its `comment TextureFile` lines (the header ends well before).
_PLY_HEADER_BYTES = 1 << 16


def texture_files(mesh: Path) -> list[Path]:
    """The image files a mesh refers to, found without reading the mesh: PLY `comment TextureFile` lines
    of the header, OBJ `mtllib` files and their `map_*` images, glTF buffer and image `uri`s (GLB embeds
    its images); relative to the mesh's folder, sorted, missing files included (they hash as missing)."""
    folder, suffix = mesh.parent, mesh.suffix.lower()
    names: list[str] = []
    try:
        if suffix == ".ply":
            with open(mesh, "rb") as fh:
                header = fh.read(_PLY_HEADER_BYTES).split(b"end_header", 1)[0].decode("latin-1")
            names = re.findall(r"^comment\s+TextureFile\s+(.+?)\s*$", header, re.MULTILINE)
        elif suffix == ".obj":
            libs = re.findall(r"^mtllib\s+(.+?)\s*$", mesh.read_text(errors="replace"), re.MULTILINE)
            names = list(libs)
            for lib in libs:
                if (folder / lib).is_file():
                    names += [m.split()[-1] for m in re.findall(r"^\s*map_\w+\s+(.+?)\s*$",
                                                                (folder / lib).read_text(errors="replace"),
                                                                re.MULTILINE)]
        elif suffix == ".gltf":
            doc = json.loads(mesh.read_text(errors="replace"))
            names = [e["uri"] for key in ("buffers", "images") for e in doc.get(key, [])
                     if isinstance(e, dict) and isinstance(e.get("uri"), str) and not e["uri"].startswith("data:")]
    except (OSError, ValueError):
        return []
    return sorted({folder / n for n in names})


def mesh_version(mesh: Path) -> str:
    """Data version of a site's mesh: `file_version` of its bytes, combined with the versions of the
    texture files it refers to (`texture_files`) when there are any, so a changed texture atlas re-runs
    what reads the mesh's colours."""
    textures = texture_files(mesh)
    if not textures:
        return file_version(mesh)
    blob = [file_version(mesh)] + [f"{t.name}:{file_version(t)}" for t in textures]
    return hashlib.sha256(json.dumps(blob).encode()).hexdigest()[:16]


def param_source_names() -> list[str]:
    """Names of the parameter source assets: one per section, plus one per class for [viewpoints] and
    one for the [mission] keys the energy model reads (`MissionParams.energy_keys`) and one for the [report]
    keys the evaluation samples read (`ReportParams.sample_keys`, read by the coverage closure too)."""
    names = [f"{section}_params" for section in SECTIONS]
    names += [f"viewpoints_{cls}_params" for cls in PHOTO_CLASSES]
    names.append("mission_settle_params")
    names.append("report_samples_params")
    return names


def param_versions(params_file: Path) -> dict[str, str]:
    """Data version of each parameter source for one site.toml: `values_fingerprint` of the section's
    effective values (defaults filled in); [viewpoints] is split into each class's own keys
    (`ViewpointParams.class_keys`, one source per class) and the rest, [mission] into
    `MissionParams.energy_keys` (mission_settle_params) and the rest, [report] into `ReportParams.sample_keys`
    (report_samples_params) and the rest.

    An invalid file versions every source by its raw bytes, so the next run re-executes and reports
    the error instead of silently using defaults.
    """
    try:
        params = PlanParams.from_toml(params_file)
    except ParameterError:
        raw = "invalid:" + file_version(params_file)
        return {name: raw for name in param_source_names()}
    versions = {}
    for section in SECTIONS:
        values = params.group(section).to_dict()
        if section == "viewpoints":
            for cls in PHOTO_CLASSES:
                versions[f"viewpoints_{cls}_params"] = values_fingerprint(
                    {k: values.pop(k) for k in ViewpointParams.class_keys(cls)})
        if section == "mission":
            versions["mission_settle_params"] = values_fingerprint(
                {k: values.pop(k) for k in MissionParams.energy_keys})
        if section == "report":
            versions["report_samples_params"] = values_fingerprint(
                {k: values.pop(k) for k in ReportParams.sample_keys})
        versions[f"{section}_params"] = values_fingerprint(values)
    return versions


def site_versions(site: SiteInputs) -> dict[str, str]:
    """Data versions of all source assets of one site (mesh + parameter sources)."""
    return {SITE_MESH: mesh_version(site.mesh), **param_versions(site.params_file)}


class SiteStore(dg.ConfigurableResource):
    """Resolves a site partition to its mesh and parameters: a folder under `sites_dir`, else the files
    registered for that partition in the Dagster instance."""

    sites_dir: str = "data/sites"

    def sites(self, instance: dg.DagsterInstance | None = None) -> dict[str, SiteInputs]:
        return discover_sites(self.sites_dir, instance)

    def site(self, context) -> SiteInputs:
        """The site of an asset's (or check's) partition; context: its execution context."""
        name = context.partition_key
        site = folder_site(self.sites_dir, name) or registered_site(context.instance, name)
        if site is None:
            raise dg.Failure(f"site {name!r}: no folder with a mesh under {self.sites_dir} and no mesh registered "
                             "for this partition; add the folder or run `semplan plan MESH --site NAME`")
        return site

    def params(self, context) -> PlanParams:
        """The parameters of an asset's (or check's) partition."""
        return PlanParams.from_toml(self.site(context).params_file)
