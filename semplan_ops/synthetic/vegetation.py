"""Trees of the synthetic generator: crowns as height fields draped to the ground (and over roofs)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from shapely.geometry import Point, box

#: Crown shapes: "dome" (a broadleaf: a dome on a skirt), "cone" (a conifer), "flat" (an umbrella crown).
TREE_SHAPES: tuple[str, ...] = ("dome", "cone", "flat")

#: Base crown colour (RGB in [0, 1]); each tree gets a tint around it.
TREE_COLOR = np.array([0.20, 0.33, 0.14])

#: Crowns reach at most this many radii from the trunk (the lobes of the outline).
CROWN_REACH = 1.35


@dataclass(frozen=True)
class Tree:
    """center (x, y) m; radius, height m; phases of the crown outline's lobes; tint RGB; shape."""

    center: tuple[float, float]
    radius: float
    height: float
    phases: tuple[float, float, float]
    tint: tuple[float, float, float]
    shape: str = "dome"

    @property
    def crown(self):
        """The disc (shapely) the crown stays within."""
        return Point(self.center).buffer(self.radius * CROWN_REACH)


def make_tree(rng, center, radius: float, height: float, shape: str = "dome") -> Tree:
    """A tree at `center` with a random tint and lobed outline (draws 3 tint offsets, then 3 phases)."""
    tint = tuple(TREE_COLOR + rng.normal(0, 0.035, 3))
    phases = tuple(rng.uniform(0, 2 * np.pi, 3))
    return Tree((float(center[0]), float(center[1])), float(radius), float(height), phases, tint, shape)


def place_trees(rng, n_trees: int, half: float, buildings, waters, roads, cars,
                shapes: tuple[str, ...] = ("dome",)) -> list[Tree]:
    """Trees in clusters and a few singles; crowns keep 3 m from buildings, 2 m from water, 1 m from roads.
    `waters` are polygons; `roads` (centre line, width); `shapes` the crown shapes to draw from (one
    shape draws nothing, so the default keeps the original sequence of random draws)."""
    fps = [b.footprint for b in buildings]
    others = list(waters) + [line.buffer(w / 2, cap_style="flat") for line, w in roads] + [c.footprint for c in cars]
    clear = [2.0] * len(waters) + [1.0] * (len(roads) + len(cars))
    site_inner = box(-half, -half, half, half).buffer(-2.0)
    n_clusters = max(1, n_trees // 8)
    clusters = rng.uniform(-half * 0.8, half * 0.8, (n_clusters, 2))
    trees: list[Tree] = []
    for i in range(n_trees):
        for _ in range(60):
            single = rng.uniform() < 0.25
            c = rng.uniform(-half, half, 2) if single else clusters[i % n_clusters] + rng.normal(0, 9.0, 2)
            radius, height = rng.uniform(2.5, 6.0), rng.uniform(6.0, 16.0)
            crown = Point(c).buffer(radius * CROWN_REACH)
            if site_inner.contains(crown) and all(crown.distance(f) > 3.0 for f in fps) and \
                    all(crown.distance(o) > m for o, m in zip(others, clear)):
                tint = tuple(TREE_COLOR + rng.normal(0, 0.035, 3))
                shape = shapes[0] if len(shapes) == 1 else shapes[int(rng.integers(len(shapes)))]
                if shape == "cone":
                    radius = radius * 0.7
                trees.append(Tree((float(c[0]), float(c[1])), radius, height,
                                  tuple(rng.uniform(0, 2 * np.pi, 3)), tint, shape))
                break
    return trees


def overhanging_trees(rng, buildings, n: int, half: float, avoid=(), shapes=("dome",)) -> list[Tree]:
    """`n` trees standing beside buildings (trunk 0.3-0.9 crown radii outside a wall) whose crowns reach
    over the roof edge: taller than the building's top by 1.5-5 m. `avoid`: polygons the trunk keeps
    1 m from (water, roads, other footprints are checked by the caller's layout). Trees that find no
    spot in 40 tries are skipped; the caller counts them."""
    site_inner = box(-half, -half, half, half).buffer(-2.0)
    fps = [b.footprint for b in buildings]
    trees: list[Tree] = []
    if not buildings:
        return trees
    for _ in range(n):
        for _ in range(40):
            b = buildings[int(rng.integers(len(buildings)))]
            ring = b.footprint.exterior
            p = np.asarray(ring.interpolate(rng.uniform(0, ring.length)).coords[0])
            radius = rng.uniform(3.0, 5.5)
            # Outward normal: from the footprint's nearest interior side through the wall point.
            probe = np.array(b.footprint.centroid.coords[0])
            out = p - probe
            out /= max(np.linalg.norm(out), 1e-9)
            c = p + out * radius * rng.uniform(0.3, 0.9)
            trunk = Point(c)
            if not site_inner.contains(trunk.buffer(radius * CROWN_REACH)) or \
                    any(f.distance(trunk) < 1.0 for f in fps) or any(a.distance(trunk) < 1.0 for a in avoid):
                continue
            height = b.ridge_h + rng.uniform(1.5, 5.0)
            shape = shapes[0] if len(shapes) == 1 else shapes[int(rng.integers(len(shapes)))]
            trees.append(make_tree(rng, c, radius, height, shape))
            break
    return trees


def crown_height(trees: list[Tree], xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Crown height above the ground (N,) at points (N,2) and the index of the tallest covering tree (N,),
    -1 where no crown covers the point (before leaf-clump noise)."""
    height = np.zeros(len(xy))
    owner = np.full(len(xy), -1, dtype=np.int64)
    for i, t in enumerate(trees):
        r_max = t.radius * CROWN_REACH
        near = np.flatnonzero((np.abs(xy[:, 0] - t.center[0]) < r_max) & (np.abs(xy[:, 1] - t.center[1]) < r_max))
        d = xy[near] - t.center
        theta = np.arctan2(d[:, 1], d[:, 0])
        p = t.phases
        r_theta = t.radius * (1 + 0.15 * np.cos(theta - p[0]) + 0.10 * np.cos(2 * theta - p[1])
                              + 0.06 * np.cos(3 * theta - p[2]))
        q = np.hypot(d[:, 0], d[:, 1]) / r_theta
        inside = q < 1.0
        if t.shape == "cone":
            # A conifer: a cone from a 20 % skirt to the tip.
            h = np.where(inside, t.height * (0.2 + 0.8 * (1 - q)), 0.0)
        elif t.shape == "flat":
            # An umbrella crown: a flat top falling off at the rim.
            h = np.where(inside, t.height * (0.6 + 0.4 * np.sqrt(np.clip(1 - q ** 4, 0, None))), 0.0)
        else:
            # A dome on a skirt: photogrammetry sees the crown top from above and drapes its rim to the ground.
            h = np.where(inside, t.height * (0.5 + 0.5 * np.sqrt(np.clip(1 - q * q, 0, None))), 0.0)
        better = h > height[near]
        height[near[better]] = h[better]
        owner[near[better]] = i
    return height, owner


def canopy(trees: list[Tree], xy: np.ndarray, rng) -> tuple[np.ndarray, np.ndarray]:
    """Canopy height above the ground (N,) with leaf-clump noise (one normal draw per point) and the index
    of the tallest covering tree (N,), -1 none."""
    height, owner = crown_height(trees, xy)
    # Leaf clumps: crowns are lumpy at the decimetre-to-metre scale.
    lumps = rng.normal(0, 0.35, len(xy))
    height = np.where(height > 0, np.maximum(height + lumps * np.minimum(height, 1.0), 0.0), 0.0)
    return height, owner
