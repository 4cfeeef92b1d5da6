"""§3.6 flight energy model and the collapsed energy graph over the final viewpoints.

Energy of a leg (paper eq. in §3.6, after [55]):

    E_ij = d_ij (m g)^{3/2} / (v sqrt(2 rho A))  +  1/2 C_D rho S v^2 d_ij          [J]

i.e. (induced power + parasitic drag power) x flight time d_ij / v. Three documented additions,
each an option of `[route]` that is on by default because the paper's form is physically short of a
real flight:

- `calibrate_hover`: the ideal (momentum-theory) induced power (m g)^{3/2} / sqrt(2 rho A) = 40.6 W for
  the Mavic 3E is well below its real hover power, 77 Wh / 45 min = 102.7 W (rated endurance). The
  induced term is divided by the figure of merit eta = P_ideal / P_rated, so hovering costs P_rated.
- `climb_work`: m g dz for every metre climbed (no recovery when descending: a multirotor does not
  regenerate).
- `photo_stop_s`: the vehicle stops for each `stop` capture (a single pose: point targets, facade
  points); each such photo adds P_hover x photo_stop_s. Photos of a strip flown on the move (capture
  `distance`, fixed gimbal, distance trigger) add no stop: the strip is flown at its strip speed
  (`strip_speed`: the survey speed, bounded by motion blur, v x exposure <= GSD / 2, and by the camera's
  shortest interval between shots, v <= photo spacing / interval), and its legs cost the energy per
  metre at that speed. Such a strip is held still for `[mission] settle_s` at each of its two ends (the
  mission's hold before the distance trigger starts and after its last photo, `mission.waypoints`):
  P_hover x 2 settle_s per strip flown on the move (`strip_settle_s`).

Default vehicle (DJI Mavic 3E, DESIGN.md): take-off mass 0.915 kg and 77 Wh battery (DJI spec sheet);
45 min rated flight time (DJI spec, used as the hover endurance); 9453F propellers, 9.4 in = 0.2388 m
diameter, so the total rotor swept area is A = 4 pi (0.1194 m)^2 = 0.179 m^2. Estimates, not measured:
C_D ~ 1.0 (bluff body, typical for small quadcopters) and frontal area S ~ 0.028 m^2 (body about
0.22 m x 0.10 m plus arms, seen from the front); survey speed 5 m/s; sea-level air 1.225 kg/m^3.

Energy graph: nodes are the home point plus the viewpoints, each flight strip collapsed to its two end
nodes (a strip is flown whole, in either direction); see `build_energy_graph`. A leg blocked by the
safety shell is flown around the obstacle at the leg's altitude when that is cheaper than over it.

The evaluator's energy (the paper's §3.6 model, for comparisons between plans) is `paper_energy_j`:
distance flown x the ideal-rotor energy per metre at the survey speed, no hover, no climb term.
"""

from __future__ import annotations

import math
import dataclasses
import functools
from dataclasses import dataclass

import numba
import numpy as np
import pandas as pd

from scipy.spatial import cKDTree

from semplan_ops.core.params import CameraParams, MissionParams, RouteParams
from semplan_ops.safety.shell import dsm_footprint, grow_dsm
from semplan_ops.core.errors import InfeasiblePlanError
from semplan_ops.viewpoints.camera import gsd_from_distance
from semplan_ops.viewpoints.columns import CAPTURE_DISTANCE, CAPTURE_STOP, ON_STRIP_COLUMN, strip_capture

G_ACC = 9.80665  # standard gravity, m/s^2

#: Height margin added above the dilated shell for an over-the-shell detour, m (numerical slack).
_DETOUR_MARGIN_M = 0.05
#: Pairs per chunk for the exact (collider) segment test, to bound memory.
_CHUNK = 200_000
#: Encodes a view-id pair (a, b), -1 <= a < b < _KEY_BASE - 1, as one sortable int64.
_KEY_BASE = np.int64(1 << 31)
#: A home point whose shell column is this far above it lies under a roof, m.
_HOME_UNDER_ROOF_M = 2.0
#: Around-the-obstacle detours are tried for the blocked legs among each node's this many nearest nodes
#: (the legs a good tour can use; the solvers' candidate lists are shorter).
_AROUND_NEIGHBOURS = 24
#: Legs per chunk of `build_energy_graph` (~0.3 KB of temporaries a leg).
_LEG_CHUNK = 200_000
#: Photos of a strip closer than this (m) cannot be distance-triggered; the strip stops per photo.
_MIN_TRIGGER_SPACING_M = 0.5
#: Lateral offsets tried for an around detour, in multiples of (clearance + one cell).
_AROUND_OFFSETS = (1.0, 1.5, 2.0, 3.0, 4.0, 6.0, 8.0, 12.0, 16.0)


@dataclass(frozen=True)
class EnergyModel:
    """Leg and photo energies of the survey vehicle (J). Build it with `EnergyModel.from_params`."""

    mass_kg: float
    speed_m_s: float
    air_density: float
    rotor_area_m2: float
    drag_coefficient: float
    frontal_area_m2: float
    battery_wh: float
    hover_endurance_min: float
    calibrate_hover: bool = True
    climb_work: bool = True
    photo_stop_s: float = 2.0
    strip_settle_s: float = 0.0

    def __post_init__(self):
        checks = {"speed_m_s": self.speed_m_s, "mass_kg": self.mass_kg, "air_density": self.air_density,
                  "rotor_area_m2": self.rotor_area_m2, "battery_wh": self.battery_wh,
                  "hover_endurance_min": self.hover_endurance_min}
        for key, value in checks.items():
            if not (math.isfinite(value) and value > 0):
                raise InfeasiblePlanError(f"[route] {key} = {value!r}: must be a finite number > 0")
        for key in ("drag_coefficient", "frontal_area_m2", "photo_stop_s", "strip_settle_s"):
            value = getattr(self, key)
            if not (math.isfinite(value) and value >= 0):
                raise InfeasiblePlanError(f"[route] {key} = {value!r}: must be a finite number >= 0")

    @classmethod
    def from_params(cls, route: RouteParams, mission: MissionParams = MissionParams()) -> "EnergyModel":
        """The energy model of the `[route]` section; the hold at the ends of a strip flown on the move is
        `[mission] settle_s` (what the mission files hold there)."""
        return cls(mass_kg=route.mass_kg, speed_m_s=route.speed_m_s, air_density=route.air_density,
                   rotor_area_m2=route.rotor_area_m2, drag_coefficient=route.drag_coefficient,
                   frontal_area_m2=route.frontal_area_m2, battery_wh=route.battery_wh,
                   hover_endurance_min=route.hover_endurance_min, calibrate_hover=route.calibrate_hover,
                   climb_work=route.climb_work, photo_stop_s=route.photo_stop_s, strip_settle_s=mission.settle_s)

    @property
    def weight_n(self) -> float:
        """m g, N."""
        return self.mass_kg * G_ACC

    @property
    def ideal_induced_power_w(self) -> float:
        """Momentum-theory hover power (m g)^{3/2} / sqrt(2 rho A), W (the paper's lift term / time)."""
        return self.weight_n ** 1.5 / math.sqrt(2.0 * self.air_density * self.rotor_area_m2)

    @property
    def rated_hover_power_w(self) -> float:
        """Battery energy over the rated endurance, W (77 Wh / 45 min = 102.7 W for the Mavic 3E)."""
        return self.battery_wh * 3600.0 / (self.hover_endurance_min * 60.0)

    @property
    def efficiency(self) -> float:
        """Figure of merit eta = P_ideal / P_rated when calibrated, else 1 (the paper's ideal rotor)."""
        return self.ideal_induced_power_w / self.rated_hover_power_w if self.calibrate_hover else 1.0

    @property
    def hover_power_w(self) -> float:
        """Power of the induced term, W: P_ideal / eta (= P_rated when calibrated)."""
        return self.ideal_induced_power_w / self.efficiency

    @property
    def drag_power_w(self) -> float:
        """Parasitic drag power 1/2 C_D rho S v^3, W."""
        return 0.5 * self.drag_coefficient * self.air_density * self.frontal_area_m2 * self.speed_m_s ** 3

    @property
    def energy_per_metre_j(self) -> float:
        """(induced + drag power) / v, J/m: the distance term of E_ij."""
        return (self.hover_power_w + self.drag_power_w) / self.speed_m_s

    @property
    def climb_n(self) -> float:
        """Work per metre climbed, J/m (= N): m g with `climb_work`, else 0."""
        return float(self.weight_n) if self.climb_work else 0.0

    def energy_per_metre_at(self, speed_m_s) -> np.ndarray:
        """(induced + drag power at speed v) / v, J/m, for speeds (scalar or array, m/s, > 0)."""
        v = np.asarray(speed_m_s, dtype=np.float64)
        drag = 0.5 * self.drag_coefficient * self.air_density * self.frontal_area_m2 * v ** 3
        return (self.hover_power_w + drag) / v

    @property
    def paper_energy_per_metre_j(self) -> float:
        """The paper's E_ij / d_ij at the survey speed, J/m: ideal rotor, no hover, no climb (§3.6)."""
        v = self.speed_m_s
        return (self.ideal_induced_power_w + 0.5 * self.drag_coefficient * self.air_density
                * self.frontal_area_m2 * v ** 3) / v

    def paper_energy_j(self, path_length_m) -> np.ndarray:
        """Energy (J) of flying path_length_m (m) by the paper's distance-proportional model (§3.6)."""
        return np.asarray(path_length_m, dtype=np.float64) * self.paper_energy_per_metre_j

    @property
    def photo_energy(self) -> float:
        """Energy of one photo stop, J: P_hover x photo_stop_s."""
        return self.hover_power_w * self.photo_stop_s

    @property
    def settle_energy(self) -> float:
        """Energy of the hold at one end of a strip flown on the move, J: P_hover x strip_settle_s."""
        return self.hover_power_w * self.strip_settle_s

    def leg_energy(self, a, b, speed_m_s=None) -> np.ndarray:
        """Energy (J) of the straight legs a -> b; a, b (N, 3) LOCAL metres -> (N,) float64, flown at
        speed_m_s (scalar or (N,), m/s; None = the survey speed).

        d_ij is the 3D length; with `climb_work` the climb m g max(z_b - z_a, 0) is added.
        """
        a = np.atleast_2d(np.asarray(a, dtype=np.float64))
        b = np.atleast_2d(np.asarray(b, dtype=np.float64))
        per_m = self.energy_per_metre_j if speed_m_s is None else self.energy_per_metre_at(speed_m_s)
        e = np.linalg.norm(b - a, axis=1) * per_m
        if self.climb_work:
            e = e + self.weight_n * np.maximum(b[:, 2] - a[:, 2], 0.0)
        return e

    def path_energy(self, points) -> float:
        """Energy (J) of the polyline through points (k, 3), k >= 1 (0 for a single point)."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        return float(self.leg_energy(p[:-1], p[1:]).sum()) if len(p) > 1 else 0.0

    def battery_percent(self, energy_j) -> np.ndarray:
        """Energy (J, scalar or array) as % of one full battery: J / (battery_wh x 3600) x 100."""
        return np.asarray(energy_j, dtype=np.float64) / (self.battery_wh * 3600.0) * 100.0


@dataclass
class EnergyGraph:
    """Complete directed energy graph over home + collapsed strips + point views.

    Node 0 is the home point; each flight strip contributes two nodes (its first and last view by
    strip_order) joined by a forced edge; every other view is one node.

    - cost (n, n) float64 J: energy of the transit leg node i -> node j (straight, or the shortest safe
      detour); diagonal 0; inf = no safe leg. Home legs include the vertical take-off / landing.
      Climb work makes it asymmetric, but only through a potential: c[i, j] - c[j, i] =
      m g (z_j - z_i) whatever path is flown, so any closed tour costs the same as with the symmetric
      part (c + c.T) / 2 and the solvers work on that exactly (see `symmetric_cost`).
      A sparse graph (more than `[route] dense_graph_max_nodes` nodes) has cost of shape (0, 0) and
      stores its legs instead: leg_ptr (n + 1,), leg_to (m,), leg_cost (m,) J, the legs i -> leg_to[k]
      for k in leg_ptr[i]:leg_ptr[i + 1], each row sorted by leg_to and the set symmetric (i -> j stored
      iff j -> i is): each node's `[route] graph_neighbours` nearest nodes by straight-leg energy, both
      ends of its strip and home, costed exactly like the dense legs. Any other leg is costed on demand
      (`leg_costs`): straight when it is surely clear of the d_safe-grown shell on demand_grid (the
      outer dilated shell tops, (gx, gy) m, cell demand_cell m from demand_origin (2,) LOCAL, sampled
      every demand_step m, clearance demand_clearance m), else over the shell; straight energy is
      energy_per_m_j x length + climb_n x metres climbed. A dense graph has leg_ptr of length 0 and an
      empty demand_grid.
    - node_view_ids (n,) int64 (-1 for home), node_xyz (n, 3) LOCAL, node_strip (n,) int64 strip_id or -1,
      node_partner (n,) int64: the other end of the node's strip or -1.
    - strips: strip_ids (S,), strip_nodes (S, 2) node indices (first, last end), strip_view_ids
      concatenated views of each strip in strip_order, strip_offsets (S + 1,), strip_cost (S, 2) J:
      internal legs flown first -> last [:, 0] and last -> first [:, 1] (photo stops excluded), flown at
      strip_speed (S,) m/s, plus the settle holds at both ends of a strip flown on the move
      (2 x `EnergyModel.settle_energy`); strip_stops (S,) int64: photos of the strip taken at a stop (0
      for a strip flown on the move, all its views otherwise).
    - over-the-shell detours of the blocked legs (graph legs and strip-internal legs), compact because
      a site can have ~10^5-10^6 of them: detour_keys (b, 2) int64 view-id pairs (a < b, home = -1),
      sorted; detour_corners (b, 2, 3) LOCAL: the corner above a and the corner above b of the leg
      a -> b, NaN where the corner coincides with its end point (no vertical leg there). Use `detour`.
      detour_around (b,) bool: the detour goes around the obstacle at the leg's altitude (else over it).
    - takeoff (3,): the point above home reached by the vertical take-off (first waypoint of every home
      leg, see `takeoff_point`); views: view_ids, view_xyz, view_pitch_deg, view_yaw_deg (sorted by strip),
      view_on_move (N,) bool: the photo is taken on the move (capture "distance"), else at a stop.
    - node_cluster (n,) int64: the group a node's view belongs to for the flight order (a building's
      views share its building_id >= 0; terrain and unassigned views -2 - class code; home -1). The
      solvers charge `[route] cluster_switch_j` on legs between two classes only (`aco._switches`: two
      buildings count as one class).
    - photo_energy_j: energy of one photo stop; settle_energy_j: energy of the hold at one end of a strip
      flown on the move (included in strip_cost).
    """

    cost: np.ndarray
    node_view_ids: np.ndarray
    node_xyz: np.ndarray
    node_strip: np.ndarray
    node_partner: np.ndarray
    strip_ids: np.ndarray
    strip_nodes: np.ndarray
    strip_view_ids: np.ndarray
    strip_offsets: np.ndarray
    strip_cost: np.ndarray
    view_ids: np.ndarray
    view_xyz: np.ndarray
    view_pitch_deg: np.ndarray
    view_yaw_deg: np.ndarray
    photo_energy_j: float
    home: np.ndarray
    takeoff: np.ndarray
    detour_keys: np.ndarray
    detour_corners: np.ndarray
    detour_around: np.ndarray
    strip_speed: np.ndarray
    strip_stops: np.ndarray
    view_on_move: np.ndarray
    node_cluster: np.ndarray
    leg_ptr: np.ndarray
    leg_to: np.ndarray
    leg_cost: np.ndarray
    demand_grid: np.ndarray
    demand_origin: np.ndarray
    demand_cell: float
    demand_step: float
    demand_clearance: float
    energy_per_m_j: float
    climb_n: float
    settle_energy_j: float = 0.0

    @property
    def n_nodes(self) -> int:
        return len(self.node_view_ids)

    @property
    def is_sparse(self) -> bool:
        """The legs are a sparse set (leg_ptr, leg_to, leg_cost) plus on-demand legs, not the (n, n) cost."""
        return len(self.leg_ptr) > 0

    @property
    def n_legs(self) -> int:
        """Directed legs held: n (n - 1) for a dense graph, the stored ones for a sparse one."""
        return len(self.leg_to) if self.is_sparse else self.n_nodes * (self.n_nodes - 1)

    def demand_args(self) -> tuple:
        """The on-demand leg inputs of the numba kernels (`_demand_leg`), in order."""
        return (self.demand_grid, float(self.demand_origin[0]), float(self.demand_origin[1]), float(self.demand_cell),
                float(self.demand_step), float(self.demand_clearance), float(self.energy_per_m_j), float(self.climb_n))

    def leg_costs(self, a, b) -> np.ndarray:
        """Energies (J) of the transit legs node a[k] -> node b[k]; a, b (m,) int node indices -> (m,)
        float64 (0 where a == b). Dense: cost[a, b]. Sparse: the stored leg, else the on-demand leg."""
        a = np.asarray(a, dtype=np.int64).reshape(-1)
        b = np.asarray(b, dtype=np.int64).reshape(-1)
        if not self.is_sparse:
            return self.cost[a, b]
        return _sparse_costs(self.leg_ptr, self.leg_to, self.leg_cost, self.node_xyz, a, b, *self.demand_args())

    def stored_leg(self, a: int, b: int) -> int:
        """Index into leg_to / leg_cost of the stored leg node a -> node b of a sparse graph, -1 if none."""
        return int(_lookup(self.leg_ptr, self.leg_to, int(a), int(b)))

    @functools.cached_property
    def _node_of_view(self) -> dict:
        return {int(v): k for k, v in enumerate(self.node_view_ids)}

    @property
    def n_photos(self) -> int:
        return len(self.view_ids)

    @property
    def n_stops(self) -> int:
        """Photos taken at a stop (each costs photo_energy_j)."""
        return int((~self.view_on_move).sum())

    def dense_cost(self) -> np.ndarray:
        """(n, n) energies of every transit leg: `cost`, or a sparse graph's stored and on-demand legs
        (n^2 floats: for references such as LKH on graphs of a few thousand nodes)."""
        if not self.is_sparse:
            return self.cost
        n = self.n_nodes
        out = np.empty((n, n))
        cols = np.arange(n)
        for i in range(n):
            out[i] = self.leg_costs(np.full(n, i), cols)
        return out

    def symmetric_cost(self) -> np.ndarray:
        """(c + c.T) / 2, (n, n): exact for closed tours (the climb asymmetry is a potential)."""
        c = self.dense_cost()
        return 0.5 * (c + c.T)

    @functools.cached_property
    def _encoded_keys(self) -> np.ndarray:
        return self.detour_keys[:, 0] * _KEY_BASE + self.detour_keys[:, 1]

    @property
    def n_detours(self) -> int:
        return len(self.detour_keys)

    def detour(self, view_a: int, view_b: int) -> np.ndarray:
        """Intermediate waypoints (k, 3) LOCAL of the leg view_a -> view_b (home = -1), k = 0 if straight.
        Home legs start (end) with the vertical take-off (landing) at `takeoff`."""
        lo, hi = min(view_a, view_b), max(view_a, view_b)
        keys = self.detour_keys
        t = np.searchsorted(self._encoded_keys, lo * _KEY_BASE + hi) if len(keys) else 0
        if len(keys) and t < len(keys) and keys[t, 0] == lo and keys[t, 1] == hi:
            mid = self.detour_corners[t]
            mid = mid[np.isfinite(mid[:, 0])]
        else:
            mid = self._demand_detour(lo, hi)
        if lo == -1:
            mid = np.vstack([self.takeoff[None], mid]) if not np.allclose(self.takeoff, self.home) else mid
        return mid if view_a < view_b else mid[::-1]

    def _demand_detour(self, view_lo: int, view_hi: int) -> np.ndarray:
        """Corners (k, 3), k <= 2, of the on-demand leg view_lo -> view_hi of a sparse graph (none for a
        stored straight leg, a leg that is not between two graph nodes, or a dense graph)."""
        if not self.is_sparse or view_lo < 0:
            return np.zeros((0, 3))
        a, b = self._node_of_view.get(view_lo), self._node_of_view.get(view_hi)
        if a is None or b is None or self.stored_leg(a, b) >= 0:
            return np.zeros((0, 3))
        p, q = self.node_xyz[a], self.node_xyz[b]
        _, _, h = _demand_leg(p[0], p[1], p[2], q[0], q[1], q[2], *self.demand_args())
        if not np.isfinite(h):
            return np.zeros((0, 3))
        corners = _corner_pair(np.array([[p[0], p[1], max(h, p[2])]]), np.array([[q[0], q[1], max(h, q[2])]]),
                               p[None], q[None])[0]
        return corners[np.isfinite(corners[:, 0])]

    def to_arrays(self) -> dict[str, np.ndarray]:
        """Flat numpy arrays (for Zarr), scalars as (1,) arrays; `from_arrays` inverts it."""
        return {f.name: np.array([getattr(self, f.name)]) if f.type == "float" else getattr(self, f.name)
                for f in dataclasses.fields(self)}

    @classmethod
    def from_arrays(cls, arrays: dict) -> "EnergyGraph":
        """Inverse of `to_arrays` (accepts any mapping of array-likes, e.g. a Zarr group)."""
        return cls(**{f.name: float(np.asarray(arrays[f.name])[0]) if f.type == "float" else np.asarray(arrays[f.name])
                      for f in dataclasses.fields(cls)})


# ---------------------------------------------------------------------------------------------------
# Shell access: a dilated top-elevation grid gives a conservative free test and the detour altitude.

@dataclass(frozen=True)
class _DilatedShell:
    """Shell top elevations dilated two ways on one padded grid indexed [ix, iy] (i along x, like
    DSMShell); off the grid there is nothing to avoid. grid: outer dilation (a superset of what the
    collider tests against), inner: the collider's own footprint (a subset)."""

    grid: np.ndarray
    inner: np.ndarray
    origin_xy: np.ndarray
    cell: float
    step: float


def _dilated_shell(shell, radius: float) -> _DilatedShell:
    """Grey dilations of the shell top elevations by `radius` m.

    The collider grows each cell over the cells whose box lies within `radius` of it (`inner`, the same
    footprint); a sample point stands for the segment within step/2 = cell/4, which may lie in a
    neighbouring cell, so `grid` widens that footprint by one cell: free on `grid` implies free for the
    collider, and a sample below `inner` + radius in its own cell is blocked for it.
    """
    # Empty cells hold base_z (DSMShell), which also floors the collider: keep them as obstacles.
    elev = np.asarray(shell.elevation, dtype=np.float64)
    elev = np.where(np.isfinite(elev), elev, shell.base_z)
    cell = float(shell.cell_size)
    k = int(math.ceil(radius / cell)) + 2
    grid = grow_dsm(elev, dsm_footprint(radius, cell, slack_cells=2, reach_cells=k), pad_cells=k)
    # The collider's footprint: box-to-box within radius, stopping at ceil(radius / cell) cells (its padding).
    inner = grow_dsm(elev, dsm_footprint(radius, cell, slack_cells=1, reach_cells=math.ceil(radius / cell)),
                     pad_cells=k)
    origin = np.asarray(shell.origin_xy, dtype=np.float64) - k * cell
    return _DilatedShell(grid=grid, inner=inner, origin_xy=origin, cell=cell, step=0.5 * cell)


@numba.njit(cache=True)
def _scan_one(px, py, pz, qx, qy, qz, grid, inner, ox, oy, cell, step):
    """Walk the segment p->q at `step` m: (min of z - grid, max of grid under it, min of z - inner), inf /
    -inf off the grid."""
    nx, ny = grid.shape
    dx = qx - px
    dy = qy - py
    dz = qz - pz
    length = math.sqrt(dx * dx + dy * dy + dz * dz)
    k = int(math.ceil(length / step)) + 1
    gap = np.inf
    top = -np.inf
    own = np.inf
    for t in range(k):
        f = t / (k - 1) if k > 1 else 0.0
        x = px + f * dx
        y = py + f * dy
        z = pz + f * dz
        ix = int(math.floor((x - ox) / cell))
        iy = int(math.floor((y - oy) / cell))
        if ix < 0 or iy < 0 or ix >= nx or iy >= ny:
            continue
        h = grid[ix, iy]
        top = max(top, h)
        gap = min(gap, z - h)
        own = min(own, z - inner[ix, iy])
    return gap, top, own


@numba.njit(cache=True)
def _scan_segments(p, q, grid, inner, ox, oy, cell, step):
    """Walk segments p->q (m, 3) at `step` m. Per segment: min of z - grid, max of grid under the
    footprint, min of z - inner (inf / -inf off the grid)."""
    m = p.shape[0]
    min_gap = np.empty(m)
    max_elev = np.empty(m)
    min_raw = np.empty(m)
    for s in range(m):
        min_gap[s], max_elev[s], min_raw[s] = _scan_one(p[s, 0], p[s, 1], p[s, 2], q[s, 0], q[s, 1], q[s, 2],
                                                         grid, inner, ox, oy, cell, step)
    return min_gap, max_elev, min_raw


@numba.njit(cache=True)
def _segment_energy(ax, ay, az, bx, by, bz, per_m, climb_n):
    """`EnergyModel.leg_energy` of one segment a->b: length x per_m + climb_n x metres climbed, J."""
    dx = bx - ax
    dy = by - ay
    dz = bz - az
    return math.sqrt(dx * dx + dy * dy + dz * dz) * per_m + climb_n * max(dz, 0.0)


@numba.njit(cache=True)
def _demand_leg(px, py, pz, qx, qy, qz, grid, ox, oy, cell, step, clearance, per_m, climb_n):
    """An on-demand leg p->q of a sparse graph: (e_pq, e_qp, h) J, J, m. Straight (h = -inf) when every
    sample is clearance + step/2 above the outer dilated shell `grid` (then the collider finds it free
    too, see `_blocked`); else over the shell at h = the highest grid top under it + clearance + step/2 +
    _DETOUR_MARGIN_M (climb at p, level, descend at q: `_over_shell`)."""
    gap, top, _ = _scan_one(px, py, pz, qx, qy, qz, grid, grid, ox, oy, cell, step)
    if gap > clearance + 0.5 * step:
        return (_segment_energy(px, py, pz, qx, qy, qz, per_m, climb_n),
                _segment_energy(qx, qy, qz, px, py, pz, per_m, climb_n), -np.inf)
    h = top + clearance + 0.5 * step + _DETOUR_MARGIN_M
    z1 = max(h, pz)
    z2 = max(h, qz)
    e_pq = (_segment_energy(px, py, pz, px, py, z1, per_m, climb_n)
            + _segment_energy(px, py, z1, qx, qy, z2, per_m, climb_n)
            + _segment_energy(qx, qy, z2, qx, qy, qz, per_m, climb_n))
    e_qp = (_segment_energy(qx, qy, qz, qx, qy, z2, per_m, climb_n)
            + _segment_energy(qx, qy, z2, px, py, z1, per_m, climb_n)
            + _segment_energy(px, py, z1, px, py, pz, per_m, climb_n))
    return e_pq, e_qp, h


@numba.njit(cache=True)
def _lookup(ptr, to, i, j):
    """Index of the stored leg i -> j (binary search in row i of the sorted leg_to), -1 if none."""
    lo = ptr[i]
    hi = ptr[i + 1]
    end = hi
    while lo < hi:
        mid = (lo + hi) // 2
        if to[mid] < j:
            lo = mid + 1
        else:
            hi = mid
    return lo if lo < end and to[lo] == j else -1


@numba.njit(cache=True)
def _sparse_costs(ptr, to, cost, xyz, a, b, grid, ox, oy, cell, step, clearance, per_m, climb_n):
    """`EnergyGraph.leg_costs` of a sparse graph: the stored leg a[k] -> b[k], else the on-demand one."""
    out = np.empty(a.shape[0])
    for s in range(a.shape[0]):
        i = a[s]
        j = b[s]
        if i == j:
            out[s] = 0.0
            continue
        k = _lookup(ptr, to, i, j)
        if k >= 0:
            out[s] = cost[k]
        else:
            out[s] = _demand_leg(xyz[i, 0], xyz[i, 1], xyz[i, 2], xyz[j, 0], xyz[j, 1], xyz[j, 2], grid, ox, oy,
                                 cell, step, clearance, per_m, climb_n)[0]
    return out


def _scan(dil: _DilatedShell, p, q):
    return _scan_segments(np.ascontiguousarray(p, dtype=np.float64), np.ascontiguousarray(q, dtype=np.float64),
                          dil.grid, dil.inner, dil.origin_xy[0], dil.origin_xy[1], dil.cell, dil.step)


def _blocked(collider, dil: _DilatedShell, p, q, clearance: float) -> tuple[np.ndarray, np.ndarray]:
    """(m,) bool: segment p->q comes closer than clearance to the shell (`collider.segments_blocked`),
    and (m,) the highest outer-dilated grid top under each segment (m; -inf off the grid), which the
    legs' detours over the shell are set by (`_over_shell`).

    Two sure cases are settled on the grid first: free when every sample is clearance + step/2 above the
    outer dilation; blocked when a sample is less than clearance above the inner one (the collider's
    grown top of the sample's cell). The collider decides the rest, in chunks.
    """
    gap, top, own = _scan(dil, p, q)
    blocked = own < clearance
    unsure = np.flatnonzero(~(gap > clearance + 0.5 * dil.step) & ~blocked)
    for s in range(0, len(unsure), _CHUNK):
        idx = unsure[s:s + _CHUNK]
        blocked[idx] = np.asarray(collider.segments_blocked(p[idx], q[idx], clearance), dtype=bool)
    return blocked, top


def _over_shell(dil: _DilatedShell, p, q, top, clearance: float):
    """Over-the-shell detours of the legs p->q (m, 3): climb at p to the safe altitude H over the leg's
    footprint (top (m,): the highest outer-dilated grid top under it, from `_blocked`), fly level,
    descend at q. Returns the two corner points (m, 3) each; a corner at or below its end point's height
    is the end point itself (no vertical leg there)."""
    h = np.where(np.isfinite(top), top, -np.inf) + clearance + 0.5 * dil.step + _DETOUR_MARGIN_M
    c1 = p.copy()
    c2 = q.copy()
    c1[:, 2] = np.maximum(h, p[:, 2])
    c2[:, 2] = np.maximum(h, q[:, 2])
    return c1, c2


def _around(model: EnergyModel, dil: _DilatedShell, p, q, clearance: float, speed):
    """Cheapest detour around the obstacle at the leg's altitude for legs p->q (b, 3).

    Candidates at z = max(z_p, z_q), offset sideways by each of `_AROUND_OFFSETS` x (clearance + cell) on
    either side: the leg shifted parallel (corners above p + o and q + o) and a single corner beside its
    midpoint. A candidate counts only when all its segments are sure-free on the outer dilated grid (no
    collider call needed). Returns e_pq (b,), e_qp (b,) (inf where no candidate is free) and corners
    (b, 2, 3) (NaN for an unused second corner).
    """
    b = len(p)
    zc = np.maximum(p[:, 2], q[:, 2])
    u = q[:, :2] - p[:, :2]
    norm = np.linalg.norm(u, axis=1)
    u = np.where(norm[:, None] > 1e-9, u / np.maximum(norm, 1e-9)[:, None], np.array([1.0, 0.0]))
    perp = np.stack([-u[:, 1], u[:, 0]], axis=1)
    unit = clearance + dil.cell
    best_e = np.full(b, np.inf)
    best_pq = np.full(b, np.inf)
    best_qp = np.full(b, np.inf)
    corners = np.full((b, 2, 3), np.nan)
    limit = clearance + 0.5 * dil.step
    speed = None if speed is None else np.broadcast_to(np.asarray(speed, dtype=np.float64), (b,))
    for shape in ("shift", "corner"):
        # Within a shape the detour grows longer with the offset, so a leg with a free candidate at one
        # offset tries no wider one (same choices as trying them all, fewer shell walks).
        todo = np.ones(b, dtype=bool)
        for k in _AROUND_OFFSETS:
            rows = np.flatnonzero(todo)
            if len(rows) == 0:
                break
            pr, qr, zr, wr = p[rows], q[rows], zc[rows], perp[rows]
            sr = None if speed is None else speed[rows]
            found = np.zeros(len(rows), dtype=bool)
            for o in (k * unit, -k * unit):
                if shape == "shift":
                    c1 = np.column_stack([pr[:, :2] + o * wr, zr])
                    c2 = np.column_stack([qr[:, :2] + o * wr, zr])
                    segs = ((pr, c1), (c1, c2), (c2, qr))
                else:
                    c1 = np.column_stack([0.5 * (pr[:, :2] + qr[:, :2]) + o * wr, zr])
                    c2 = c1
                    segs = ((pr, c1), (c1, qr))
                free = np.ones(len(rows), dtype=bool)
                for a_, b_ in segs:
                    free &= _scan(dil, a_, b_)[0] > limit
                if not free.any():
                    continue
                found |= free
                e_pq = sum(model.leg_energy(a_, b_, sr) for a_, b_ in segs)
                e_qp = sum(model.leg_energy(b_, a_, sr) for a_, b_ in segs)
                better = free & (e_pq + e_qp < best_e[rows])
                at = rows[better]
                best_e[at] = (e_pq + e_qp)[better]
                best_pq[at], best_qp[at] = e_pq[better], e_qp[better]
                corners[at, 0] = c1[better]
                corners[at, 1] = c2[better] if shape == "shift" else np.nan
            todo[rows[found]] = False
    return best_pq, best_qp, corners


def _legs_with_detours(model: EnergyModel, collider, dil, p, q, clearance, speed=None, around=None):
    """Energies both ways of the legs p->q (m, 3) flown at speed (None = survey speed, or (m,) m/s), and
    the detours of the blocked ones: over the shell, or around the obstacle at the leg's altitude
    (`_around`) where around (m,) bool allows it and that is cheaper both ways summed.

    Returns e_pq (m,), e_qp (m,), blocked index array (b,), corners (b, 2, 3) (p side, q side; NaN where a
    corner coincides with its end point), around (b,) bool (the detour goes around).
    """
    e_pq = model.leg_energy(p, q, speed)
    e_qp = model.leg_energy(q, p, speed)
    hit, top = _blocked(collider, dil, p, q, clearance)
    blocked = np.flatnonzero(hit)
    c1, c2 = _over_shell(dil, p[blocked], q[blocked], top[blocked], clearance)
    pb, qb = p[blocked], q[blocked]
    sb = None if speed is None else np.broadcast_to(np.asarray(speed, dtype=np.float64), (len(p),))[blocked]
    e_pq[blocked] = model.leg_energy(pb, c1, sb) + model.leg_energy(c1, c2, sb) + model.leg_energy(c2, qb, sb)
    e_qp[blocked] = model.leg_energy(qb, c2, sb) + model.leg_energy(c2, c1, sb) + model.leg_energy(c1, pb, sb)
    corners = _corner_pair(c1, c2, pb, qb)
    flown_around = np.zeros(len(blocked), dtype=bool)
    if around is not None and len(blocked):
        try_ = np.flatnonzero(np.asarray(around, dtype=bool)[blocked])
        if len(try_):
            rows = blocked[try_]
            a_pq, a_qp, a_corners = _around(model, dil, p[rows], q[rows], clearance,
                                            None if sb is None else sb[try_])
            cheaper = a_pq + a_qp < e_pq[rows] + e_qp[rows]
            e_pq[rows[cheaper]] = a_pq[cheaper]
            e_qp[rows[cheaper]] = a_qp[cheaper]
            corners[try_[cheaper]] = a_corners[cheaper]
            flown_around[try_[cheaper]] = True
    return e_pq, e_qp, blocked, corners, flown_around


def _corner_pair(c1, c2, p, q) -> np.ndarray:
    """(b, 2, 3) detour corners, NaN where a corner coincides with its end point (p for c1, q for c2)."""
    out = np.stack([c1, c2], axis=1)
    out[c1[:, 2] <= p[:, 2], 0] = np.nan
    out[c2[:, 2] <= q[:, 2], 1] = np.nan
    return out


def strip_speed(gsd_m, spacing_m, camera: CameraParams, survey_speed_m_s: float) -> np.ndarray:
    """Speed (m/s) of strips flown on the move: the survey speed, bounded by motion blur (v x exposure
    <= GSD / 2) and by the camera's shortest interval between shots (v <= photo spacing / interval).
    gsd_m, spacing_m: scalars or (S,) arrays, m (the strip's finest GSD and shortest photo spacing)."""
    gsd = np.asarray(gsd_m, dtype=np.float64)
    spacing = np.asarray(spacing_m, dtype=np.float64)
    blur = 0.5 * gsd / camera.exposure_s
    interval = spacing / camera.min_shot_interval_s
    return np.minimum(np.minimum(blur, interval), survey_speed_m_s)


_VIEW_COLUMNS = ("view_id", "x", "y", "z", "pitch_deg", "yaw_deg", "strip_id", "strip_order")


def takeoff_point(home, collider, d_safe: float) -> np.ndarray:
    """The point (3,) above home where the vertical take-off has d_safe clearance to the shell around
    it: the max shell elevation within d_safe of home + d_safe (and at least home itself)."""
    dil = _dilated_shell(collider.shell, d_safe)
    h = np.asarray(home, dtype=np.float64)
    _, top, _ = _scan(dil, h[None], h[None])
    z = top[0] + d_safe + 0.5 * dil.step + _DETOUR_MARGIN_M if np.isfinite(top[0]) else h[2]
    return np.array([h[0], h[1], max(z, h[2])])


def _dilated_top(shell, point) -> float:
    """Highest shell top (m) of the cell under point (3,) and its 8 neighbours, -inf off the grid."""
    dil = _dilated_shell(shell, 0.0)
    p = np.asarray(point, dtype=np.float64)[None]
    return float(_scan(dil, p, p)[1][0])


def check_home(home, collider) -> np.ndarray:
    """Validate the home point (3,) LOCAL: finite, not inside a building (shell top > 2 m above it).

    Raises InfeasiblePlanError naming `[site] takeoff`. Returns home as float64 (3,).
    """
    h = np.asarray(home, dtype=np.float64).reshape(-1)
    if h.shape != (3,) or not np.all(np.isfinite(h)):
        raise InfeasiblePlanError(f"[site] takeoff: home point {h.tolist()} must be 3 finite LOCAL coordinates")
    # The home point stands on the ground, i.e. on a shell cell's top: test a point just above it, so a
    # home inside a building (or under a roof) is caught while one on open ground passes.
    probe = h + np.array([0.0, 0.0, _HOME_UNDER_ROOF_M])
    if bool(np.asarray(collider.point_inside(probe[None]))[0]):
        top = _dilated_top(collider.shell, h)
        raise InfeasiblePlanError(f"[site] takeoff: home point {h.round(2).tolist()} (LOCAL) is inside a building of the "
                         f"safety shell (shell top at z = {top:.1f} m, {top - h[2]:.1f} m above it); give a take-off "
                         "point on open ground")
    return h


def _cluster_codes(v: pd.DataFrame) -> np.ndarray:
    """Flight-order group (N,) int64 of sorted views: building_id when >= 0, else -2 - class code; a stop
    flown inside a strip's gap (`strip_gaps.ON_STRIP_COLUMN` >= 0) takes the group of that strip, so
    flying it between the strip's pieces is no switch of class."""
    from semplan_ops.core.labels import CLASS_NAMES

    bid = v["building_id"].to_numpy(np.int64) if "building_id" in v.columns else np.full(len(v), -1)
    code_of = {name: code for code, name in CLASS_NAMES.items()}
    cls = v["class"].to_numpy() if "class" in v.columns else np.full(len(v), "")
    code = np.array([code_of.get(c, 0) for c in cls], dtype=np.int64)
    out = np.where(bid >= 0, bid, -2 - code)
    if ON_STRIP_COLUMN in v.columns:
        host = v[ON_STRIP_COLUMN].to_numpy(np.int64)
        sid = v["strip_id"].to_numpy(np.int64)
        on, strips = np.flatnonzero(host >= 0), np.flatnonzero(sid >= 0)
        if len(on) and len(strips):
            first = pd.Series(strips, index=sid[strips]).groupby(level=0).first()
            known = np.isin(host[on], first.index.to_numpy())
            out[on[known]] = out[first.loc[host[on[known]]].to_numpy()]
    return out


def build_energy_graph(views: pd.DataFrame, collider, d_safe: float, model: EnergyModel, home,
                       camera: CameraParams = CameraParams(), *,
                       neighbours: int = RouteParams().graph_neighbours,
                       dense_max_nodes: int = RouteParams().dense_graph_max_nodes) -> EnergyGraph:
    """Collapsed complete energy graph over home + views (§3.6).

    views: internal viewpoint table (view_id, x, y, z LOCAL m, pitch_deg, yaw_deg, strip_id (-1 = point
    view), strip_order; optional capture ("stop" | "distance", missing = all "stop"), target_x/y/z,
    building_id, class); collider: `ShellCollider` (with `.shell`, `.segments_blocked`, `.point_inside`);
    d_safe: clearance to the safety shell, m; home (3,) LOCAL home point (validated by `check_home`);
    camera: exposure and shot interval for the strip speed.

    A strip is flown on the move when its views ask for it (capture "distance") and its gimbal is still
    fixed along it after the safety adjustments (`columns.strip_capture`) and its photos are apart;
    otherwise each of its photos is a stop. A leg whose straight segment comes closer than d_safe to the
    shell is flown around the obstacle at the leg's altitude (legs among each node's nearest nodes, when
    cheaper) or over the shell (climb at the start to the safe altitude over its footprint, level,
    descend at the end); with a 2.5D shell and no altitude ceiling that detour always exists, so no cost
    is infinite. Legs to and from home take off / land vertically at home to `takeoff_point`.
    Strip-internal legs get the same treatment, at the strip speed.

    Up to dense_max_nodes nodes (`[route] dense_graph_max_nodes`) every leg is costed (the (n, n) cost);
    above, only each node's `neighbours` (`[route] graph_neighbours`) nearest legs, its strip's and home's
    are, and the rest are on-demand legs (see `EnergyGraph`).
    """
    missing = [c for c in _VIEW_COLUMNS if c not in views.columns]
    if missing:
        raise InfeasiblePlanError(f"views table lacks columns {missing}; expected {list(_VIEW_COLUMNS)}")
    if not (math.isfinite(d_safe) and d_safe > 0):
        raise InfeasiblePlanError(f"[safety] d_safe = {d_safe!r}: must be > 0")
    xyz_all = views[["x", "y", "z"]].to_numpy(dtype=np.float64)
    if len(views) == 0:
        raise InfeasiblePlanError("no viewpoints to connect: the views table is empty")
    if not np.all(np.isfinite(xyz_all)):
        raise InfeasiblePlanError("views table has non-finite x/y/z")
    if views["view_id"].duplicated().any() or (views["view_id"] < 0).any():
        raise InfeasiblePlanError("views table: view_id must be unique and >= 0")
    if "capture" in views.columns:
        bad = ~views["capture"].isin((CAPTURE_STOP, CAPTURE_DISTANCE))
        if bad.any():
            raise InfeasiblePlanError(f"views table: capture must be 'stop' or 'distance', got "
                                      f"{sorted(set(views['capture'][bad].astype(str)))[:3]}")
    home = check_home(home, collider)
    dil = _dilated_shell(collider.shell, d_safe)
    lift = takeoff_point(home, collider, d_safe)

    v = views.sort_values(["strip_id", "strip_order", "view_id"], kind="stable").reset_index(drop=True)
    vid = v["view_id"].to_numpy(np.int64)
    sid = v["strip_id"].to_numpy(np.int64)
    xyz = v[["x", "y", "z"]].to_numpy(np.float64)
    pitch = v["pitch_deg"].to_numpy(np.float64)
    yaw = v["yaw_deg"].to_numpy(np.float64)
    asked = (v["capture"] == CAPTURE_DISTANCE).to_numpy() if "capture" in v.columns else np.zeros(len(v), bool)
    on_move = asked & (strip_capture(sid, pitch, yaw) == CAPTURE_DISTANCE)
    # Runs of equal strip_id (>= 0) with >= 2 views are strips; the rest are point views.
    starts = np.flatnonzero(np.r_[True, sid[1:] != sid[:-1]])
    ends = np.r_[starts[1:], len(v)]
    is_strip = (sid[starts] >= 0) & (ends - starts >= 2)
    if {"target_x", "target_y", "target_z"} <= set(v.columns):
        target = v[["target_x", "target_y", "target_z"]].to_numpy(np.float64)
        gsd = np.asarray(gsd_from_distance(np.linalg.norm(xyz - target, axis=1), camera), dtype=np.float64)
    else:
        gsd = np.full(len(v), np.nan)

    node_rows, node_partner, node_strip = [0], [-1], [-1]
    strip_ids, strip_nodes, strip_views, strip_offsets = [], [], [], [0]
    internal_p, internal_strip, speeds, stops = [], [], [], []
    for s, e, strip in zip(starts, ends, is_strip):
        if not strip:
            on_move[s:e] = False
            for r in range(s, e):
                node_rows.append(r + 1)
                node_partner.append(-1)
                node_strip.append(-1)
            continue
        # On the move only when every photo asks for it, the gimbal is fixed and the photos are apart.
        spacing = np.linalg.norm(np.diff(xyz[s:e], axis=0), axis=1)
        moving = bool(on_move[s:e].all()) and spacing.min() > _MIN_TRIGGER_SPACING_M and np.isfinite(gsd[s:e]).all()
        on_move[s:e] = moving
        speeds.append(float(strip_speed(gsd[s:e].min(), spacing.min(), camera, model.speed_m_s)) if moving
                      else model.speed_m_s)
        stops.append(0 if moving else e - s)
        a = len(node_rows)
        node_rows += [s + 1, e]
        node_partner += [a + 1, a]
        node_strip += [int(sid[s])] * 2
        strip_ids.append(int(sid[s]))
        strip_nodes.append((a, a + 1))
        strip_views.append(vid[s:e])
        strip_offsets.append(strip_offsets[-1] + e - s)
        internal_p.append(np.arange(s, e - 1))
        internal_strip.append(np.full(e - s - 1, len(strip_ids) - 1))
    # Row 0 of `pts` is home; view row r is pts[r + 1].
    pts = np.vstack([home[None], xyz])
    pts_vid = np.r_[-1, vid]
    rows = np.asarray(node_rows, dtype=np.int64)
    n = len(rows)
    cluster = np.r_[-1, _cluster_codes(v)][rows]

    node_partner = np.asarray(node_partner, dtype=np.int64)
    sparse = n > dense_max_nodes
    if sparse:
        # Stored legs: each node's nearest by straight-leg energy, its strip partner, home with every node.
        ii, jj = _sparse_pairs(pts[rows], model, neighbours, node_partner)
    else:
        # Graph legs: all node pairs i < j.
        ii, jj = np.triu_indices(n, k=1)
        # Around-detours only for the legs a good tour can use: among each node's nearest nodes.
        near = np.zeros((n, n), dtype=bool)
        k = min(_AROUND_NEIGHBOURS, n - 1)
        if k > 0:
            _, nn = cKDTree(pts[rows]).query(pts[rows], k=k + 1)
            near[np.repeat(np.arange(n), k + 1), nn.ravel()] = True
            near |= near.T
    home_leg = ii == 0
    # The legs in chunks, so only one chunk's leg temporaries are held at a time (same values). Home legs
    # start at the take-off point above home.
    parts = []
    for lo in range(0, len(ii), _LEG_CHUNK):
        c_ii, c_jj = ii[lo:lo + _LEG_CHUNK], jj[lo:lo + _LEG_CHUNK]
        p = pts[rows[c_ii]]
        p[c_ii == 0] = lift
        # A sparse graph stores only near legs: each may go around.
        allow = (c_ii != 0) if sparse else near[c_ii, c_jj] & (c_ii != 0)
        e1, e2, b, c, a = _legs_with_detours(model, collider, dil, p, pts[rows[c_jj]], d_safe, around=allow)
        parts.append((e1, e2, b + lo, c, a))
    e_pq, e_qp, blk = (_concat_taking(parts, i) for i in range(3))
    # The detour tables stay in their chunks until the strip legs' are added: one concatenation.
    corners = [x[3] for x in parts]
    arounds = [x[4] for x in parts]
    del parts
    near = None  # (a dense graph's) read by the loop only
    climb = model.leg_energy(home[None], lift[None])[0]
    descend = model.leg_energy(lift[None], home[None])[0]
    e_pq[home_leg] += climb
    e_qp[home_leg] += descend
    if sparse:
        src, dst = np.r_[ii, jj], np.r_[jj, ii]
        by_row = np.lexsort((dst, src))
        legs = {"leg_ptr": np.r_[0, np.cumsum(np.bincount(src, minlength=n))].astype(np.int64),
                "leg_to": dst[by_row].astype(np.int64), "leg_cost": np.r_[e_pq, e_qp][by_row]}
        del src, dst, by_row
        cost = np.zeros((0, 0))
        demand = {"demand_grid": dil.grid, "demand_origin": np.asarray(dil.origin_xy, dtype=np.float64),
                  "demand_cell": float(dil.cell), "demand_step": float(dil.step)}
    else:
        legs = {"leg_ptr": np.zeros(0, np.int64), "leg_to": np.zeros(0, np.int64), "leg_cost": np.zeros(0)}
        cost = np.zeros((n, n))
        cost[ii, jj] = e_pq
        cost[jj, ii] = e_qp
        demand = {"demand_grid": np.zeros((0, 0)), "demand_origin": np.zeros(2), "demand_cell": 0.0,
                  "demand_step": 0.0}
    # The detour tables are the graph's largest arrays (a dense graph of a site with many blocked legs:
    # ~1M detours, 48 B of corners each): the leg arrays and each table's parts are let go as soon as
    # they are used, and the corners are put in key order in place, so one copy of them is held.
    keys = [np.c_[pts_vid[rows[ii[blk]]], pts_vid[rows[jj[blk]]]]]
    del ii, jj, blk, e_pq, e_qp, home_leg
    n_strips = len(strip_ids)
    strip_cost = np.zeros((n_strips, 2))
    if n_strips:
        ip = np.concatenate(internal_p)
        ist = np.concatenate(internal_strip)
        sp, sq = xyz[ip], xyz[ip + 1]
        f_pq, f_qp, sblk, s_corners, s_around = _legs_with_detours(model, collider, dil, sp, sq, d_safe,
                                                            speed=np.asarray(speeds)[ist],
                                                            around=np.ones(len(ip), dtype=bool))
        hold = np.where(np.asarray(stops) == 0, 2.0 * model.settle_energy, 0.0)
        strip_cost[:, 0] = np.bincount(ist, weights=f_pq, minlength=n_strips) + hold
        strip_cost[:, 1] = np.bincount(ist, weights=f_qp, minlength=n_strips) + hold
        keys.append(np.c_[vid[ip[sblk]], vid[ip[sblk] + 1]])
        corners.append(s_corners)
        arounds.append(s_around)
    keys = _concat_taking(keys).astype(np.int64, copy=False)
    corners = np.ascontiguousarray(_concat_taking(corners).reshape(-1, 2, 3))
    # Key order a < b: legs stored b -> a swap their corners.
    swap = keys[:, 0] > keys[:, 1]
    keys[swap] = keys[swap][:, ::-1]
    corners[swap] = corners[swap][:, ::-1]
    del swap
    order = np.argsort(keys[:, 0] * _KEY_BASE + keys[:, 1], kind="stable")
    _take_rows_in_place(corners.reshape(len(corners), 6), order)  # = corners[order], without a copy
    around = _concat_taking(arounds)[order]

    return EnergyGraph(
        cost=cost, node_view_ids=pts_vid[rows].astype(np.int64), node_xyz=pts[rows],
        node_strip=np.asarray(node_strip, dtype=np.int64), node_partner=node_partner,
        strip_ids=np.asarray(strip_ids, dtype=np.int64), strip_nodes=np.asarray(strip_nodes, dtype=np.int64).reshape(-1, 2),
        strip_view_ids=np.concatenate(strip_views).astype(np.int64) if strip_views else np.zeros(0, np.int64),
        strip_offsets=np.asarray(strip_offsets, dtype=np.int64), strip_cost=strip_cost,
        view_ids=vid, view_xyz=xyz, view_pitch_deg=pitch, view_yaw_deg=yaw, photo_energy_j=float(model.photo_energy),
        home=home, takeoff=lift, detour_keys=keys[order], detour_corners=corners, detour_around=around,
        strip_speed=np.asarray(speeds, dtype=np.float64), strip_stops=np.asarray(stops, dtype=np.int64),
        view_on_move=on_move.astype(bool), node_cluster=cluster.astype(np.int64), **legs, **demand,
        demand_clearance=float(d_safe), energy_per_m_j=float(model.energy_per_metre_j),
        climb_n=model.climb_n, settle_energy_j=float(model.settle_energy))


@numba.njit(cache=True)
def _take_rows_in_place(a, order):
    """a[:] = a[order] for a C-contiguous (m, k) array and a permutation order (m,), in place: each cycle
    of the permutation is followed once, one row held aside (O(m) time, m bools besides)."""
    done = np.zeros(len(order), dtype=np.bool_)
    held = np.empty(a.shape[1], dtype=a.dtype)
    for start in range(len(order)):
        if done[start]:
            continue
        held[:] = a[start]
        k = start
        while True:
            done[k] = True
            src = order[k]
            if src == start:
                a[k] = held
                break
            a[k] = a[src]
            k = src


def _concat_taking(parts: list, field: int | None = None) -> np.ndarray:
    """np.concatenate of parts (arrays; or, with field, item `field` of each tuple in parts) that lets
    go of each part once it is copied (the list's reference to it is dropped), so the parts and the
    whole are not held at once. A single part is returned as it is (no copy)."""
    def take(i):
        if field is None:
            part, parts[i] = parts[i], None
        else:
            row = list(parts[i])
            part, row[field] = row[field], None
            parts[i] = tuple(row)
        return part

    if len(parts) == 1:
        return take(0)
    first = parts[0] if field is None else parts[0][field]
    out = np.empty((sum(len(p if field is None else p[field]) for p in parts), *first.shape[1:]),
                   dtype=np.result_type(*[p if field is None else p[field] for p in parts]))
    at = 0
    for i in range(len(parts)):
        part = take(i)
        out[at:at + len(part)] = part
        at += len(part)
    return out


def _sparse_pairs(xyz, model: EnergyModel, neighbours: int, partner) -> tuple[np.ndarray, np.ndarray]:
    """Node pairs (ii (m,), jj (m,)) i < j, unique and sorted, of a sparse graph over nodes xyz (n, 3)
    (node 0 home): each other node with its `neighbours` nearest other nodes by the symmetric straight-leg
    energy (length x energy per metre + m g |dz| / 2 with climb work; chosen among its 2 x neighbours
    nearest in 3D), with its strip partner (partner (n,), -1 for none), and home with every node."""
    n = len(xyz)
    m = n - 1
    k = min(neighbours, m - 1)
    near = min(2 * k, m - 1)
    pts = xyz[1:]
    _, nn = cKDTree(pts).query(pts, k=near + 1)
    src = np.arange(m)[:, None]
    delta = pts[nn] - pts[src]
    e = np.linalg.norm(delta, axis=2) * model.energy_per_metre_j + 0.5 * model.climb_n * np.abs(delta[..., 2])
    e[nn == src] = np.inf
    pick = np.take_along_axis(nn, np.argsort(e, axis=1, kind="stable")[:, :k], axis=1)
    strip = np.flatnonzero(partner >= 0)
    a = np.r_[np.repeat(np.arange(1, n), k), np.zeros(m, np.int64), strip]
    b = np.r_[pick.ravel() + 1, np.arange(1, n), partner[strip]]
    key = np.unique(np.minimum(a, b).astype(np.int64) * n + np.maximum(a, b))
    return key // n, key % n
