"""Colouring of the synthetic generator: palettes, baked sun shading, shadows and texture noise.

`DEFAULT_PALETTE` is the original generator's look (the bundled demo site); `random_palette` draws the
domain-randomised looks used to train the classifier: roofs red / brown / grey / black / green / white,
facades, ground materials (soil, grass, gravel, paving, asphalt), sun direction, wall shading, shadowed
ground and texture noise. All colours RGB in [0, 1].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
from shapely.affinity import translate

# Face parts, used for colouring only.
P_GROUND, P_WATER, P_TREE, P_WALL, P_ROOF, P_CAR = range(6)


def _rgb(*rows) -> np.ndarray:
    return np.array(rows, dtype=np.float64)


@dataclass(frozen=True)
class Palette:
    """Class colours and lighting of one site. roof_pitched / roof_flat / facades / cars: (k,3) colours
    drawn from per building; sun: unit vector towards the sun (3,); ambient: shading of a face turned away
    from the sun relative to full sun (wall and ground shading); shadow: brightness of ground in a
    building's or tree's cast shadow (1 = no shadows); texture: amplitude scale of the low-frequency
    ground texture; noise: per-face colour noise scale (x `SynthParams.color_noise`)."""

    roof_pitched: np.ndarray
    roof_flat: np.ndarray
    facades: np.ndarray
    cars: np.ndarray
    soil: np.ndarray
    grey_green: np.ndarray
    grass: np.ndarray
    asphalt: np.ndarray
    paving: np.ndarray
    gravel: np.ndarray
    sun: np.ndarray
    foliage: tuple[float, float, float] = (0.0, 0.0, 0.0)
    ambient: float = 0.65
    shadow: float = 1.0
    texture: float = 1.0
    noise: float = 1.0


_ROOF_COLORS = _rgb(
    [0.60, 0.26, 0.20],  # red tile
    [0.46, 0.32, 0.24],  # brown tile
    [0.52, 0.52, 0.53],  # grey concrete
    [0.22, 0.22, 0.25],  # dark bitumen / slate
    [0.70, 0.70, 0.68],  # light membrane
)

DEFAULT_PALETTE = Palette(
    roof_pitched=_ROOF_COLORS[[0, 1, 2, 3]],  # tiles, sheet metal, slate
    roof_flat=_ROOF_COLORS[[2, 3, 4]],  # concrete, bitumen, membrane
    facades=_rgb([0.82, 0.78, 0.70], [0.76, 0.74, 0.72], [0.86, 0.82, 0.74], [0.74, 0.66, 0.58],
                 [0.80, 0.80, 0.82]),  # lighter than the roofs
    cars=_rgb([0.85, 0.85, 0.86], [0.10, 0.10, 0.11], [0.55, 0.56, 0.58], [0.60, 0.10, 0.10],
              [0.15, 0.22, 0.45]),
    soil=_rgb(0.50, 0.43, 0.33), grey_green=_rgb(0.45, 0.47, 0.38), grass=_rgb(0.34, 0.47, 0.22),
    asphalt=_rgb(0.40, 0.40, 0.42), paving=_rgb(0.58, 0.55, 0.50), gravel=_rgb(0.62, 0.60, 0.55),
    # Direction towards the sun (azimuth 135 deg, elevation 50 deg): baked shading as in photo textures.
    sun=_rgb(0.4545, -0.4545, 0.7660),
)

# Randomised palettes draw from these families (each colour then jittered).
_ROOF_FAMILIES = _rgb(
    [0.62, 0.24, 0.18], [0.52, 0.30, 0.22], [0.48, 0.48, 0.50], [0.30, 0.31, 0.33], [0.16, 0.16, 0.18],
    [0.28, 0.40, 0.30], [0.22, 0.32, 0.26], [0.80, 0.80, 0.78], [0.68, 0.66, 0.60], [0.36, 0.40, 0.48],
)
_FACADE_FAMILIES = _rgb(
    [0.84, 0.80, 0.72], [0.76, 0.74, 0.72], [0.70, 0.52, 0.40], [0.62, 0.36, 0.28], [0.88, 0.88, 0.86],
    [0.55, 0.56, 0.58], [0.80, 0.72, 0.52], [0.66, 0.70, 0.66],
)

_FOLIAGE = _rgb([0.0, 0.0, 0.0], [0.08, 0.10, 0.0], [-0.06, -0.08, -0.04], [0.25, 0.05, -0.04],
                [0.12, 0.08, 0.04])  # summer, spring, dark conifer, autumn, dry


def random_palette(rng: np.random.Generator) -> Palette:
    """A domain-randomised palette (see the module docstring)."""
    def pick(families, k):
        idx = rng.choice(len(families), size=k, replace=False)
        return np.clip(families[idx] + rng.normal(0, 0.03, (k, 3)), 0.02, 0.98)

    az, el = rng.uniform(0, 2 * np.pi), np.radians(rng.uniform(30.0, 70.0))
    sun = np.array([np.cos(el) * np.sin(az), np.cos(el) * np.cos(az), np.sin(el)])
    foliage = _FOLIAGE[int(rng.integers(len(_FOLIAGE)))] + rng.normal(0, 0.015, 3)
    jitter = lambda c, s=0.05: np.clip(np.asarray(c) + rng.normal(0, s, 3), 0.02, 0.98)  # noqa: E731
    return Palette(
        roof_pitched=pick(_ROOF_FAMILIES, 4), roof_flat=pick(_ROOF_FAMILIES, 3),
        facades=pick(_FACADE_FAMILIES, 5), cars=DEFAULT_PALETTE.cars,
        soil=jitter([0.50, 0.43, 0.33]), grey_green=jitter([0.45, 0.47, 0.38]),
        grass=jitter([0.30, 0.46, 0.20], 0.06), asphalt=jitter([0.30, 0.30, 0.32] if rng.uniform() < 0.5
                                                               else [0.44, 0.44, 0.45], 0.03),
        paving=jitter([0.60, 0.55, 0.50], 0.06), gravel=jitter([0.64, 0.61, 0.55], 0.05),
        sun=sun, foliage=tuple(float(x) for x in foliage), ambient=float(rng.uniform(0.45, 0.8)),
        shadow=float(rng.uniform(0.45, 0.9)),
        texture=float(rng.uniform(0.5, 1.6)), noise=float(rng.uniform(0.5, 2.0)))


def smooth_field(rng, xy: np.ndarray, wavelength: float) -> np.ndarray:
    """A smooth random field (N,) in [0, 1] at points (N,2) with features of about `wavelength` metres."""
    k = 2 * np.pi / wavelength * rng.uniform(0.6, 1.4, (4, 1)) * \
        np.stack([np.cos(a := rng.uniform(0, np.pi, 4)), np.sin(a)], axis=1)
    v = np.sin(xy @ k.T + rng.uniform(0, 2 * np.pi, 4)).sum(axis=1) / 4.0
    return 0.5 + 0.5 * v


def cast_shadows(palette: Palette, casters) -> shapely.Geometry | None:
    """Union of the ground shadows of `casters` ((footprint polygon, height m) pairs) under the palette's
    sun, or None when the palette has no shadows."""
    if palette.shadow >= 1.0 or not casters:
        return None
    sun = palette.sun
    run = np.hypot(sun[0], sun[1]) / max(sun[2], 0.2)  # horizontal shadow length per metre of height
    dx, dy = -sun[0] / max(np.hypot(sun[0], sun[1]), 1e-9), -sun[1] / max(np.hypot(sun[0], sun[1]), 1e-9)
    parts = []
    for fp, h in casters:
        shift = np.array([dx, dy]) * run * h
        # The volume's shadow: the footprint, its shifted copy and every wall edge swept between them.
        for ring in [fp.exterior, *fp.interiors]:
            a = np.asarray(ring.coords)
            quads = np.stack([a[:-1], a[1:], a[1:] + shift, a[:-1] + shift], axis=1)
            parts.extend(shapely.polygons(quads).tolist())
        parts += [fp, translate(fp, *shift)]
    return shapely.union_all(parts)


def face_colors(rng, params, palette: Palette, vertices, faces, part, base, normals, roads, paved=(),
                shadows=None) -> np.ndarray:
    """Per-face RGB (F,3) float32: class colours with low-frequency texture, baked sun shading and noise.

    part (F,) int8 P_* codes; base (F,3) the per-face base colour (tree tints, water colours, roof and
    facade colours); normals (F,3) noise-free unit normals; roads: (centre line, width) asphalt strips;
    paved: (polygon, material) areas; shadows: a shapely geometry of shadowed ground or None."""
    cen = vertices[faces].mean(axis=1)
    xy = cen[:, :2]
    col = base.copy()
    ground = part == P_GROUND
    soil_mix = smooth_field(rng, xy, 60.0)[:, None]
    grass = np.clip((smooth_field(rng, xy, 45.0) - 0.5) * 4.0, 0, 1)[:, None]
    if palette.texture != 1.0:
        soil_mix = 0.5 + (soil_mix - 0.5) * palette.texture
    ground_col = (palette.soil * (1 - soil_mix) + palette.grey_green * soil_mix) * (1 - grass) + palette.grass * grass
    col[ground] = ground_col[ground]
    if roads:
        strips = shapely.union_all([line.buffer(w / 2, cap_style="flat") for line, w in roads])
        on_road = ground & shapely.contains_xy(strips, xy[:, 0], xy[:, 1])
        col[on_road] = palette.asphalt
    for poly, material in paved:
        on = ground & shapely.contains_xy(poly, xy[:, 0], xy[:, 1])
        col[on] = getattr(palette, material)
    water = part == P_WATER
    col[water] = base[water] + 0.03 * (smooth_field(rng, xy, 30.0)[water, None] - 0.5)
    tree = part == P_TREE
    if any(palette.foliage):
        col[tree] = np.clip(col[tree] + np.asarray(palette.foliage), 0.02, 0.98)
    col[tree] *= 0.85 + 0.3 * smooth_field(rng, xy, 3.0)[tree, None]
    sun, amb = palette.sun, palette.ambient
    shade = amb + (1 - amb) * np.clip(normals @ sun, 0, None)
    shade /= amb + (1 - amb) * sun[2]
    if shadows is not None:
        dark = (ground | water | tree) & shapely.contains_xy(shadows, xy[:, 0], xy[:, 1])
        shade[dark] *= palette.shadow
    # color_noise is the RMS length of the per-face RGB offset: per channel sigma = color_noise / sqrt(3),
    # so planar surfaces stay mostly within the paper's 30/255 L1 colour tolerance of their mean.
    sigma = np.where(water, 0.25, np.where(tree, 1.5, 1.0))[:, None] * params.color_noise * palette.noise / np.sqrt(3.0)
    col = col * shade[:, None] + sigma * rng.normal(0, 1, col.shape)
    return np.clip(col, 0, 1).astype(np.float32)
