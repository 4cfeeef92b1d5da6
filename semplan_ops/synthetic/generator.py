"""Deterministic synthetic proxy meshes that look like a photogrammetric mesh of a 70 m nadir flight.

A scene is one draped 2.5D triangle surface in the LOCAL frame (x east, y north, z up, metres), centred
on (0, 0): terrain; buildings with vertical facades stitched to the ground and flat / gable / hipped /
mono-pitch / dome roofs; tree canopies as noisy height fields draped down to the ground (and over roofs
they overhang; no overhang in the mesh); flat water bodies below the ground (ponds, rivers, harbour
basins); roads and paved areas; cars (small boxes, labelled ground since SUM's vehicle folds into
ground). Edges are ~0.5-1.5 x `edge_m`, vertices carry Gaussian noise of `noise_m`, faces carry colour
noise of `color_noise`, and every face a ground-truth SUM label. The layout comes from a site style
(`SynthParams.style`, see `styles/`); `SynthParams.randomise` varies the looks (see `randomise`). Every
random draw comes from `numpy.random.Generator`s seeded by the seed, so a seed gives identical arrays on
every run.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pyproj

from semplan_ops.core.errors import ParameterError
from semplan_ops.core.mesh_io import write_labelled_ply, write_site_toml
from semplan_ops.core.params import SynthParams
from semplan_ops.synthetic.buildings import BUILDING_KINDS, ROOF_OF_KIND, ROOF_TYPES, make_building
from semplan_ops.synthetic.mesh import BuildingTruth, Layout, SyntheticSite, assemble
from semplan_ops.synthetic.randomise import variety
from semplan_ops.synthetic.styles import STYLES
from semplan_ops.synthetic.terrain import Terrain

__all__ = ["BUILDING_KINDS", "ROOF_OF_KIND", "ROOF_TYPES", "STYLES", "BuildingTruth", "SyntheticSite",
           "building_scene", "generate_site", "synth_site_dir", "write_site"]


def generate_site(seed: int, params: SynthParams = SynthParams(), style: str | None = None) -> SyntheticSite:
    """Generate a synthetic site of `params.size_m` x `params.size_m` metres centred on (0, 0) in the
    layout `style` (default `params.style`; one of STYLES).

    The same seed and params give identical arrays. Raises ParameterError when the buildings do not fit.
    Water bodies, roads, cars and trees are placed as far as they fit; what did not is counted in
    `site.dropped`.
    """
    if style is not None and style != params.style:
        params = replace(params, style=style)
    params, looks = variety(seed, params)
    rng = np.random.default_rng(seed)
    half = params.size_m / 2.0
    layout = STYLES[params.style](rng, params, half, looks)
    return assemble(rng, params, layout, seed, looks.palette, params.style)


def building_scene(kind: str, seed: int = 0, params: SynthParams | None = None,
                   roof: str | None = None) -> SyntheticSite:
    """One axis-aligned building of `kind` (one of BUILDING_KINDS) centred on (0, 0) of a 60 m x 60 m
    ground patch (terrain range 0.5 m; 100 m for a hall or block), same noise model as `generate_site`.
    The building's long side runs along x; its true surface is `site.buildings[0].surface`. `roof`
    overrides the roof type where the kind draws one (house, shed, hall, slab, block, row)."""
    if kind not in BUILDING_KINDS:
        raise ParameterError(f"building_scene: unknown kind {kind!r}; choose one of {list(BUILDING_KINDS)}")
    size = 100.0 if kind in ("hall", "block", "row") else 60.0
    params = params or SynthParams(size_m=size, n_buildings=1, n_trees=0, n_water=0, n_roads=0, n_cars=0,
                                   terrain_amplitude_m=0.5)
    rng = np.random.default_rng(seed)
    half = params.size_m / 2.0
    terrain = Terrain(rng, params.terrain_amplitude_m, half)
    building = make_building(kind, rng, (0.0, 0.0), 0.0, roof=roof)
    _, looks = variety(seed, replace(params, randomise=False))
    return assemble(rng, params, Layout(half, terrain, [building]), seed, looks.palette, "building")


def utm_crs(lat: float, lon: float) -> str:
    """The WGS84 / UTM zone CRS ("EPSG:326zz" north, "EPSG:327zz" south) holding (lat, lon) degrees."""
    zone = int((lon + 180.0) // 6.0) % 60 + 1
    return f"EPSG:{(32600 if lat >= 0 else 32700) + zone}"


def write_site(site: SyntheticSite, out_dir: str | Path, name: str, origin_lat: float = 60.1699,
               origin_lon: float = 24.9384, origin_alt: float = 10.0, utm: bool | None = None) -> Path:
    """Write `out_dir/mesh.ply` (binary SUM-style PLY: double x, y, z; per-face colour and SUM `label`)
    and `out_dir/site.toml` ([site] name and geo-reference). Default: the mesh in LOCAL metres and the
    WGS84 degrees / metres of its origin. With `utm` (default `site.params.utm_offsets`): the mesh in the
    UTM zone of the origin (large offsets, e.g. x 385 km, y 6672 km; z + origin_alt) and `crs` in
    site.toml, so the local origin keeps its place on Earth. Returns out_dir."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    utm = site.params.utm_offsets if utm is None else utm
    comment = (f"Synthetic site: semplan synth --style {site.style} --seed {site.seed} "
               f"(size {site.params.size_m} m{', randomised' if site.params.randomise else ''})")
    if utm:
        crs = utm_crs(origin_lat, origin_lon)
        east, north = pyproj.Transformer.from_crs("EPSG:4326", crs, always_xy=True).transform(origin_lon, origin_lat)
        offset = np.array([east, north, origin_alt], dtype=np.float64)
        write_labelled_ply(out / "mesh.ply", site.vertices + offset, site.faces, site.face_colors, site.labels)
        write_site_toml(out / "site.toml", {"name": name, "crs": crs}, comment=comment)
        return out
    write_labelled_ply(out / "mesh.ply", site.vertices, site.faces, site.face_colors, site.labels)
    write_site_toml(out / "site.toml", {"name": name, "origin_lat": float(origin_lat),
                                        "origin_lon": float(origin_lon), "origin_alt": float(origin_alt)},
                    comment=comment)
    return out


def synth_site_dir(seed: int, out_dir: str | Path, params: SynthParams = SynthParams(), name: str = "",
                   origin_lat: float = 60.1699, origin_lon: float = 24.9384, origin_alt: float = 10.0) -> Path:
    """Generate a site from `seed` (style `params.style`) and write it to `out_dir` (mesh.ply + site.toml);
    the site name defaults to the folder name. Entry point of `semplan synth --seed N --out DIR`."""
    out = Path(out_dir)
    return write_site(generate_site(seed, params), out, name or out.name, origin_lat, origin_lon, origin_alt)
