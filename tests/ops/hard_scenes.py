"""Hard test scenes for the closure / fallback tests: 2.5D draped proxies with vertical walls.

A scene is a square grid of cells; each cell belongs to the ground or to one building, whose roof is a
height function of (x, y). Cell tops take their owner's height at their corners (vertices shared within
an owner, so roofs and ground are continuous) and vertical wall quads join neighbouring cells of
different owners, as a nadir flight's draped proxy looks. Labels are planner codes (1 ground, 3 building).
"""

from __future__ import annotations

import numpy as np

from semplan_ops.core.labels import BUILDING, GROUND


def flat(h):
    return lambda x, y: np.full(np.shape(x), float(h))


def gable(eave, ridge, y0, half_width):
    """Gable roof with its ridge along x at y = y0, eaves at y0 +- half_width."""
    return lambda x, y: eave + (ridge - eave) * np.clip(1.0 - np.abs(np.asarray(y) - y0) / half_width, 0.0, 1.0)


def draped_scene(size_m: float, buildings: list, cell_m: float = 1.0, noise_m: float = 0.0, seed: int = 0,
                 terrain=None):
    """buildings: list of (mask(x, y) -> bool, roof(x, y) -> z). Returns (vertices (V, 3), faces (F, 3),
    labels (F,)) of a size_m x size_m scene centred on (0, 0), ground at z = terrain(x, y) (default 0)."""
    n = int(round(size_m / cell_m))
    edges = (np.arange(n + 1) - n / 2) * cell_m
    cx = (edges[:-1] + edges[1:]) / 2
    X, Y = np.meshgrid(cx, cx, indexing="ij")
    owner = np.full((n, n), -1)
    for b, (mask, _) in enumerate(buildings):
        owner[mask(X, Y) & (owner < 0)] = b
    vid: dict = {}
    verts: list = []

    def vertex(i, j, o):
        key = (i, j, o)
        if key not in vid:
            x, y = edges[i], edges[j]
            z = float(buildings[o][1](np.array(x), np.array(y))) if o >= 0 else \
                (float(terrain(np.array(x), np.array(y))) if terrain is not None else 0.0)
            vid[key] = len(verts)
            verts.append((x, y, z))
        return vid[key]

    faces, labels = [], []
    for i in range(n):
        for j in range(n):
            o = owner[i, j]
            a, b, c, d = vertex(i, j, o), vertex(i + 1, j, o), vertex(i + 1, j + 1, o), vertex(i, j + 1, o)
            faces += [(a, b, c), (a, c, d)]
            labels += [BUILDING if o >= 0 else GROUND] * 2
    for i in range(n):
        for j in range(n):
            o = owner[i, j]
            for di, dj in ((1, 0), (0, 1)):
                ii, jj = i + di, j + dj
                if ii >= n or jj >= n or owner[ii, jj] == o:
                    continue
                q = owner[ii, jj]
                # shared edge corners p0 -> p1 (CCW around cell (i, j))
                if di == 1:
                    p0, p1 = (i + 1, j), (i + 1, j + 1)
                else:
                    p0, p1 = (i + 1, j + 1), (i, j + 1)
                a0, a1 = vertex(*p0, o), vertex(*p1, o)
                b0, b1 = vertex(*p0, q), vertex(*p1, q)
                za = verts[a0][2] + verts[a1][2]
                zb = verts[b0][2] + verts[b1][2]
                # the wall faces the lower side
                quad = (a0, a1, b1, b0) if za > zb else (b1, b0, a0, a1)
                faces += [(quad[0], quad[1], quad[2]), (quad[0], quad[2], quad[3])]
                labels += [BUILDING] * 2
    v = np.array(verts, dtype=np.float64)
    if noise_m > 0:
        v[:, 2] += np.random.default_rng(seed).normal(0.0, noise_m, len(v))
    return v, np.array(faces, dtype=np.int64), np.array(labels, dtype=np.int64)


def courtyard_scene(noise_m: float = 0.03, seed: int = 0):
    """80 m site: a closed perimeter block (40 x 40 m outside, 20 x 20 m yard, 15 m eaves, flat roof) and
    a 66 m^2 two-storey gable house (11 x 6 m, eaves 6 m, ridge 8.5 m) 8 m east of it."""
    block = (lambda x, y: (np.abs(x + 10) <= 20) & (np.abs(y) <= 20) & ~((np.abs(x + 10) < 10) & (np.abs(y) < 10)),
             flat(15.0))
    house = (lambda x, y: (x >= 18) & (x <= 29) & (np.abs(y - 5) <= 3), gable(6.0, 8.5, 5.0, 3.0))
    return draped_scene(80.0, [block, house], noise_m=noise_m, seed=seed)


def street_scene(noise_m: float = 0.03, seed: int = 0):
    """80 m site: two 15 m blocks (50 x 14 m, flat roofs) either side of a 9 m street, a 10 m L block and
    a 60 m^2 mono-pitch shed (eaves 3 m, high side 5 m) 6 m from it."""
    north = (lambda x, y: (np.abs(x) <= 25) & (y >= 4.5) & (y <= 18.5), flat(15.0))
    south = (lambda x, y: (np.abs(x) <= 25) & (y <= -4.5) & (y >= -18.5), flat(15.0))
    ell = (lambda x, y: ((x >= -30) & (x <= -10) & (y >= -36) & (y <= -28)) |
           ((x >= -18) & (x <= -10) & (y >= -36) & (y <= -24.5)), flat(10.0))
    shed = (lambda x, y: (x >= 2) & (x <= 12) & (y >= -36) & (y <= -30),
            lambda x, y: 3.0 + 2.0 * (np.asarray(y) + 36.0) / 6.0)
    return draped_scene(80.0, [north, south, ell, shed], noise_m=noise_m, seed=seed)


def hillside_scene(noise_m: float = 0.03, seed: int = 0):
    """80 m site on terrain rising 20 m from west to east: a 6-storey (19 m) block, two gable sheds and a
    hipped-roof house, each founded at its own ground height."""
    ground = lambda x, y: 10.0 + 20.0 * (np.asarray(x) / 80.0)  # noqa: E731

    def on_ground(x0, roof):
        return lambda x, y: ground(x0, 0.0) + roof(x, y)

    block = (lambda x, y: (np.abs(x + 15) <= 10) & (np.abs(y - 10) <= 8), on_ground(-15, flat(19.0)))
    shed1 = (lambda x, y: (np.abs(x - 15) <= 5) & (np.abs(y + 15) <= 4), on_ground(15, gable(3.0, 5.0, -15.0, 4.0)))
    shed2 = (lambda x, y: (np.abs(x - 27) <= 5) & (np.abs(y + 15) <= 4), on_ground(27, gable(3.0, 5.0, -15.0, 4.0)))
    hip = (lambda x, y: (np.abs(x - 20) <= 6) & (np.abs(y - 18) <= 5),
           on_ground(20, lambda x, y: 6.0 + 2.5 * np.clip(1.0 - np.maximum(np.abs(np.asarray(x) - 20) / 6.0,
                                                                           np.abs(np.asarray(y) - 18) / 5.0), 0, 1) * 2))
    return draped_scene(80.0, [block, shed1, shed2, hip], noise_m=noise_m, seed=seed, terrain=ground)
