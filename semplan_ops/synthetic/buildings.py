"""Buildings of the synthetic generator: footprints extruded to a roof, one factory per building kind.

An `Extrusion` is defined in its own frame (u along the long side, v across, origin at the footprint's
bounding-box centre, rotated by `angle` about z). Roof types: "flat", "gable" (ridge along u), "hipped"
(four planes; with a rectangular yard, eight: a ring roof around it), "mono-pitch" (one plane rising
across v), "dome" (a flat roof carrying a spherical cap of radius `dome_r` about the local origin).
Every roof is a function of (u, v), so the surface stays 2.5D; its crease lines (ridges, hips, valleys,
the dome's base circle) are sampled by the mesher so every roof triangle lies on one roof facet.
Heights are above the building's base (the lowest terrain point of its outline), metres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from shapely.geometry import Polygon

from semplan_ops.core.errors import ParameterError
from semplan_ops.core.labels import BUILDING

#: Roof types the generator builds.
ROOF_TYPES: tuple[str, ...] = ("flat", "gable", "hipped", "mono-pitch", "dome")

#: Building kinds of the "suburb" style (and of the original generator), in its placement order.
SUBURB_KINDS: tuple[str, ...] = ("box", "L", "U", "gable", "hipped", "tower")

#: Every building kind `make_building` (and `building_scene`) understands.
BUILDING_KINDS: tuple[str, ...] = SUBURB_KINDS + (
    "house", "shed", "hall", "slab", "domed_tower", "block", "row")

#: Roof type of the suburb kinds (the other kinds draw theirs, see `make_building`).
ROOF_OF_KIND: dict[str, str] = {
    "box": "flat", "L": "flat", "U": "flat", "gable": "gable", "hipped": "hipped", "tower": "flat",
}


@dataclass(frozen=True)
class Extrusion:
    """A footprint extruded to a roof (a building or a car). local: (k,2) CCW outer outline, not closed;
    holes: CW inner outlines (a yard: one rectangle centred in the block, so a hipped ring roof has wings of
    one width); eave_h / ridge_h above the base, m; dome_r: dome radius, m."""

    kind: str
    roof: str
    center: tuple[float, float]
    angle: float
    local: np.ndarray
    length: float
    width: float
    eave_h: float
    ridge_h: float
    label: int
    holes: tuple = ()
    dome_r: float = 0.0

    def to_world(self, uv: np.ndarray) -> np.ndarray:
        """World x, y (N,2) of local points (N,2)."""
        c, s = math.cos(self.angle), math.sin(self.angle)
        return np.column_stack([c * uv[:, 0] - s * uv[:, 1], s * uv[:, 0] + c * uv[:, 1]]) + self.center

    @property
    def rings(self) -> list[np.ndarray]:
        """Outer outline (CCW) then the holes (CW), local (k,2) each."""
        return [self.local, *self.holes]

    @property
    def local_polygon(self) -> Polygon:
        return Polygon(self.local, [h for h in self.holes])

    @property
    def footprint(self) -> Polygon:
        return Polygon(self.to_world(self.local), [self.to_world(h) for h in self.holes])

    @property
    def n_roof_facets(self) -> int:
        """Number of roof facet ids (the dome's cap counts as one curved facet)."""
        if self.roof == "gable":
            return 2
        if self.roof == "hipped":
            return 8 if self.holes else 4
        if self.roof == "dome":
            return 2
        return 1

    # -- roof shape ------------------------------------------------------------------------------

    def roof_offset(self, uv: np.ndarray) -> np.ndarray:
        """Roof height above the eaves (N,) at local points (N,2), m."""
        if self.roof == "flat":
            return np.zeros(len(uv))
        if self.roof == "mono-pitch":
            return (uv[:, 1] + self.width / 2.0) / self.width * (self.ridge_h - self.eave_h)
        if self.roof == "dome":
            return self._dome(uv)
        return self._plane_distances(uv)[0] * self._pitch()

    def roof_facet(self, uv: np.ndarray) -> np.ndarray:
        """Index (N,) of the roof facet that carries each local point (N,2)."""
        if self.roof in ("flat", "mono-pitch"):
            return np.zeros(len(uv), dtype=np.int64)
        if self.roof == "dome":
            return (np.hypot(uv[:, 0], uv[:, 1]) < self.dome_r).astype(np.int64)
        return self._plane_distances(uv)[1]

    def _pitch(self) -> float:
        half_span = self._wing() / 2.0 if self.holes else self.width / 2.0
        return (self.ridge_h - self.eave_h) / half_span

    def _wing(self) -> float:
        """Wing width of a ring block (outer half-width minus the yard's half-width), m."""
        return self.width / 2.0 - np.abs(self.holes[0][:, 1]).max()

    def _plane_distances(self, uv: np.ndarray):
        """(distance to the active roof plane's eave line (N,), its facet index (N,)) of a pitched roof:
        the lower envelope of the planes rising from the outline edges."""
        hw, hl = self.width / 2.0, self.length / 2.0
        d = [hw - uv[:, 1], hw + uv[:, 1]]
        if self.roof == "hipped":
            d += [hl - uv[:, 0], hl + uv[:, 0]]
        d = np.column_stack(d)
        dist, facet = d.min(axis=1), d.argmin(axis=1).astype(np.int64)
        if self.holes:
            # Around the yard (a rectangle centred in the block, wings of one width) the roof rises with the
            # mitred distance from the yard: the largest signed distance beyond one of its edges.
            hx, hy = np.abs(self.holes[0][:, 0]).max(), np.abs(self.holes[0][:, 1]).max()
            e = np.column_stack([uv[:, 1] - hy, -hy - uv[:, 1], uv[:, 0] - hx, -hx - uv[:, 0]])
            e_dist, e_facet = e.max(axis=1), 4 + e.argmax(axis=1)
            yard = e_dist < dist
            dist, facet = np.where(yard, e_dist, dist), np.where(yard, e_facet, facet)
        return dist, facet

    def _dome(self, uv: np.ndarray) -> np.ndarray:
        rise, rd = self.ridge_h - self.eave_h, self.dome_r
        sphere = (rd * rd + rise * rise) / (2.0 * rise)
        r2 = uv[:, 0] ** 2 + uv[:, 1] ** 2
        return np.where(r2 < rd * rd, np.sqrt(np.clip(sphere * sphere - r2, 0, None)) - (sphere - rise), 0.0)

    def creases(self) -> list[np.ndarray]:
        """Ridge, hip and valley lines (2,2) and the dome's base circle (k,2, closed), local."""
        hl, hw = self.length / 2.0, self.width / 2.0
        if self.roof == "gable":
            return [np.array([[-hl, 0.0], [hl, 0.0]])]
        if self.roof == "hipped" and self.holes:
            w2 = self._wing() / 2.0
            rl, rw = hl - w2, hw - w2
            ridge = np.array([[-rl, -rw], [rl, -rw], [rl, rw], [-rl, rw], [-rl, -rw]])
            lines = [ridge[i:i + 2] for i in range(4)]
            hx, hy = hl - 2 * w2, hw - 2 * w2
            for su in (-1.0, 1.0):
                for sv in (-1.0, 1.0):
                    lines.append(np.array([[su * hl, sv * hw], [su * rl, sv * rw]]))
                    lines.append(np.array([[su * hx, sv * hy], [su * rl, sv * rw]]))
            return lines
        if self.roof == "hipped":
            r = hl - hw
            lines = [np.array([[-r, 0.0], [r, 0.0]])]
            for su in (-1.0, 1.0):
                for sv in (-1.0, 1.0):
                    lines.append(np.array([[su * hl, sv * hw], [su * r, 0.0]]))
            return lines
        if self.roof == "dome":
            t = np.linspace(0.0, 2 * np.pi, 65)
            return [self.dome_r * np.column_stack([np.cos(t), np.sin(t)])]
        return []


# --------------------------------------------------------------------------------------------------
# Footprints of the suburb kinds (kept draw for draw: the demo site depends on it)


def _footprint_ring(kind: str, rng: np.random.Generator, scale: float = 1.0):
    """Local CCW outline (k,2), length, width, eave and ridge heights (m) of a suburb building of `kind`;
    `scale` shrinks the plan dimensions (not the heights) when a small site has no room."""
    if kind == "tower":
        length, width = rng.uniform(14, 20), rng.uniform(12, 16)
        eave = rng.uniform(32, 42)
    elif kind in ("box", "gable", "hipped"):
        length, width = rng.uniform(14, 26), rng.uniform(9, 13)
        eave = rng.uniform(5, 9) if kind != "box" else rng.uniform(7, 14)
    else:
        length, width = rng.uniform(24, 34), rng.uniform(18, 24)
        eave = rng.uniform(8, 15)
    length, width = length * scale, width * scale
    hl, hw = length / 2, width / 2
    if kind == "L":
        a, b = rng.uniform(9, 11) * scale, rng.uniform(9, 11) * scale
        ring = [(-hl, -hw), (hl, -hw), (hl, -hw + b), (-hl + a, -hw + b), (-hl + a, hw), (-hl, hw)]
    elif kind == "U":
        a, b = rng.uniform(8, 10) * scale, rng.uniform(8, 10) * scale
        ring = [(-hl, -hw), (hl, -hw), (hl, hw), (hl - a, hw), (hl - a, -hw + b), (-hl + a, -hw + b),
                (-hl + a, hw), (-hl, hw)]
    else:
        ring = [(-hl, -hw), (hl, -hw), (hl, hw), (-hl, hw)]
    ridge = eave + (rng.uniform(3.0, 5.0) if kind in ("gable", "hipped") else 0.0)
    return np.array(ring, dtype=np.float64), length, width, eave, ridge


def _rect(length: float, width: float) -> np.ndarray:
    hl, hw = length / 2.0, width / 2.0
    return np.array([(-hl, -hw), (hl, -hw), (hl, hw), (-hl, hw)], dtype=np.float64)


def _pitched_ridge(rng, eave: float, half_span: float, lo_deg: float, hi_deg: float) -> float:
    return eave + half_span * math.tan(math.radians(rng.uniform(lo_deg, hi_deg)))


def make_building(kind: str, rng: np.random.Generator, center=(0.0, 0.0), angle: float = 0.0,
                  scale: float = 1.0, roof: str | None = None, **size) -> Extrusion:
    """A building of `kind` at `center` (m) turned by `angle` (rad), plan scaled by `scale`.

    Suburb kinds (box, L, U, gable, hipped, tower) draw their sizes as the original generator did. Others:
    house: <= 70 m^2, two storeys (eaves 5.5-6.5 m), gable or hipped roof at 30-42 deg;
    shed: 14-30 x 8-14 m, eaves 3.5-5.5 m, mono-pitch roof at 8-15 deg;
    hall: 40-60 x 18-26 m, eaves 7-10 m, gable at 15-25 deg;
    slab: six storeys (eaves 18-19.5 m), 30-50 x 12-16 m, flat;
    domed_tower: 14-18 m square, flat roof at 27-33.5 m carrying a dome (radius 0.42 x the side, rise
    0.6-0.9 x its radius) that reaches 33-37 m;
    block: closed perimeter block around a yard of 14-20 m a side (`yard=(a, b)`), wings 9-12 m, eaves
    14.5-15.5 m, ring hipped roof (or flat);
    row: street block `length` x `width` (defaults 30-60 x 12-16 m), eaves 14.5-15.5 m, gable/hipped/flat.
    `roof` overrides the drawn roof type where the kind allows a choice; `size` overrides length / width /
    eave (m) of house, shed, hall, slab and row.
    """
    if kind in SUBURB_KINDS:
        ring, length, width, eave, ridge = _footprint_ring(kind, rng, scale)
        return Extrusion(kind, ROOF_OF_KIND[kind], (float(center[0]), float(center[1])), float(angle), ring,
                         length, width, eave, ridge, BUILDING)
    holes: tuple = ()
    dome_r = 0.0
    if kind == "house":
        area = rng.uniform(48.0, 70.0)
        width = size.get("width", rng.uniform(6.0, 7.6))
        length = size.get("length", max(min(area / width, 10.5), width * 1.15))
        eave = size.get("eave", rng.uniform(5.5, 6.5))
        roof = roof or ("gable" if rng.uniform() < 0.6 else "hipped")
        ridge = _pitched_ridge(rng, eave, width / 2.0, 30.0, 42.0)
    elif kind == "shed":
        length = size.get("length", rng.uniform(14.0, 30.0))
        width = size.get("width", rng.uniform(8.0, 14.0))
        eave = size.get("eave", rng.uniform(3.5, 5.5))
        roof = roof or "mono-pitch"
        ridge = eave + width * math.tan(math.radians(rng.uniform(8.0, 15.0))) if roof != "flat" else eave
    elif kind == "hall":
        length = size.get("length", rng.uniform(40.0, 60.0))
        width = size.get("width", rng.uniform(18.0, 26.0))
        eave = size.get("eave", rng.uniform(7.0, 10.0))
        roof = roof or "gable"
        ridge = _pitched_ridge(rng, eave, width / 2.0, 15.0, 25.0)
    elif kind == "slab":
        length = size.get("length", rng.uniform(30.0, 50.0))
        width = size.get("width", rng.uniform(12.0, 16.0))
        eave = size.get("eave", 6 * rng.uniform(3.0, 3.25))
        roof = roof or "flat"
        ridge = eave
    elif kind == "domed_tower":
        length = width = size.get("length", rng.uniform(14.0, 18.0))
        roof = "dome"
        dome_r = 0.42 * width
        # A cap no higher than its radius (at most a hemisphere), so the dome never overhangs.
        ridge = rng.uniform(33.0, 37.0)
        eave = size.get("eave", ridge - rng.uniform(0.6, 0.9) * dome_r)
        ridge = eave + min(ridge - eave, dome_r)
    elif kind == "block":
        a, b = size.get("yard", (rng.uniform(14.0, 20.0), rng.uniform(14.0, 20.0)))
        a, b = max(a, b), min(a, b)
        wing = size.get("wing", rng.uniform(9.0, 12.0))
        length, width = a + 2 * wing, b + 2 * wing
        eave = size.get("eave", rng.uniform(14.5, 15.5))
        roof = roof or ("hipped" if rng.uniform() < 0.6 else "flat")
        ridge = _pitched_ridge(rng, eave, wing / 2.0, 25.0, 38.0) if roof == "hipped" else eave
        holes = (_rect(a, b)[::-1].copy(),)
    elif kind == "row":
        length = size.get("length", rng.uniform(30.0, 60.0))
        width = size.get("width", rng.uniform(12.0, 16.0))
        eave = size.get("eave", rng.uniform(14.5, 15.5))
        roof = roof or ("gable", "hipped", "flat")[int(rng.integers(3))]
        ridge = _pitched_ridge(rng, eave, width / 2.0, 25.0, 38.0) if roof != "flat" else eave
    else:
        raise ParameterError(f"make_building: unknown kind {kind!r}; choose one of {list(BUILDING_KINDS)}")
    if roof not in ROOF_TYPES:
        raise ParameterError(f"make_building: unknown roof {roof!r}; choose one of {list(ROOF_TYPES)}")
    if roof == "flat":
        ridge = eave
    length, width = length * scale, width * scale
    holes = tuple(h * scale for h in holes)
    return Extrusion(kind, roof, (float(center[0]), float(center[1])), float(angle), _rect(length, width),
                     float(length), float(width), float(eave), float(ridge), BUILDING, holes, float(dome_r * scale))
