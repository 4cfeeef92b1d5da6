"""Where sites live and how their inputs are versioned.

A site is a folder `<sites_dir>/<site>/` holding `mesh.<ext>` (PLY, OBJ, OFF, GLB, GLTF) and an optional
`site.toml`. Sites planned from a mesh elsewhere (`semplan plan path/to/mesh.ply`) are recorded in a small
registry `<state_dir>/sites.json` mapping the site name to its mesh and parameter file.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
from dataclasses import dataclass
from pathlib import Path

import dagster as dg

from semplan_ops.core.params import SECTIONS, PlanParams
from semplan_ops.core.labels import PHOTO_CLASSES
from semplan_ops.core.errors import ParameterError

MESH_SUFFIXES = (".ply", ".obj", ".off", ".glb", ".gltf")
SITE_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")

#: Keys of [viewpoints] that belong to one class only: a change to one of them must not
#: invalidate the other classes' viewpoint tables, so each class gets a parameter source of its own.
CLASS_KEYS = {cls: (f"{cls}_multiplier",) for cls in PHOTO_CLASSES}
CLASS_KEYS["vegetation"] += ("vegetation_sweep_forward_overlap",)


def state_dir() -> Path:
    return Path(os.environ.get("SEMPLAN_STATE_DIR", ".semplan"))


@dataclass(frozen=True)
class SiteInputs:
    name: str
    mesh: Path
    params_file: Path


def _registry_path() -> Path:
    return state_dir() / "sites.json"


def read_registry() -> dict[str, dict[str, str]]:
    path = _registry_path()
    if not path.exists():
        return {}
    return json.loads(path.read_text())


def register_site(name: str, mesh: Path, params_file: Path) -> None:
    """Record a site whose mesh lives outside the sites directory (atomic write)."""
    reg = read_registry()
    reg[name] = {"mesh": str(Path(mesh).resolve()), "params": str(Path(params_file).resolve())}
    path = _registry_path()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(reg, indent=1, sort_keys=True))
    os.replace(tmp, path)


def find_mesh(folder: Path) -> Path | None:
    """The site's mesh file: `mesh.<ext>` first, else the only mesh-like file in the folder."""
    for suffix in MESH_SUFFIXES:
        candidate = folder / f"mesh{suffix}"
        if candidate.is_file():
            return candidate
    meshes = sorted(p for p in folder.iterdir() if p.suffix.lower() in MESH_SUFFIXES and p.is_file())
    return meshes[0] if len(meshes) == 1 else None


def discover_sites(sites_dir: str | Path) -> dict[str, SiteInputs]:
    """All sites: folders under sites_dir holding a mesh, plus registered external sites."""
    found: dict[str, SiteInputs] = {}
    base = Path(sites_dir)
    if base.is_dir():
        for folder in sorted(p for p in base.iterdir() if p.is_dir()):
            mesh = find_mesh(folder)
            if mesh is not None and SITE_NAME.match(folder.name):
                found[folder.name] = SiteInputs(folder.name, mesh, folder / "site.toml")
    for name, entry in read_registry().items():
        found.setdefault(name, SiteInputs(name, Path(entry["mesh"]), Path(entry["params"])))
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


def param_source_names() -> list[str]:
    """Names of the parameter source assets: one per section, plus one per class for [viewpoints]."""
    names = [f"{section}_params" for section in SECTIONS]
    names += [f"viewpoints_{cls}_params" for cls in PHOTO_CLASSES]
    return names


def param_versions(params_file: Path) -> dict[str, str]:
    """Data version of each parameter source for one site.toml.

    Versions hash the effective values (defaults filled in). An invalid file versions every source by
    its raw bytes, so the next run re-executes and reports the error instead of silently using defaults.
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
            for cls, keys in CLASS_KEYS.items():
                versions[f"viewpoints_{cls}_params"] = _hash({k: values.pop(k) for k in keys})
        versions[f"{section}_params"] = _hash(values)
    return versions


def _hash(values: dict) -> str:
    return hashlib.sha256(json.dumps(values, sort_keys=True).encode()).hexdigest()[:16]


def site_versions(site: SiteInputs) -> dict[str, str]:
    """Data versions of all source assets of one site (mesh + parameter sources)."""
    return {"site_mesh": file_version(site.mesh), **param_versions(site.params_file)}


class SiteStore(dg.ConfigurableResource):
    """Resolves a site partition to its mesh and parameters."""

    sites_dir: str = "data/sites"

    def sites(self) -> dict[str, SiteInputs]:
        return discover_sites(self.sites_dir)

    def site(self, name: str) -> SiteInputs:
        sites = self.sites()
        if name not in sites:
            raise dg.Failure(f"site {name!r} not found under {self.sites_dir} or in {_registry_path()}; "
                             "add a folder with a mesh file or run `semplan plan MESH --site NAME`")
        return sites[name]

    def params(self, name: str) -> PlanParams:
        return PlanParams.from_toml(self.site(name).params_file)

