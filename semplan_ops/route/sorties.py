"""§3.6 battery sorties and the route table (DESIGN.md `route.parquet`).

A tour from `semplan_ops.route.aco` visits every unit (a flight strip, flown whole in the direction the tour
gives, or a point view) once. When one battery cannot fly it, it is split into sorties: each takes off
at home, flies a contiguous run of units, returns and lands, within the usable battery
(usable_battery_fraction x battery_wh). The split points minimise the total energy, by dynamic
programming over the unit order with the exact home legs (take-off, landing, detours) of each run.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from semplan_ops.core.geometry import face_centroids
from semplan_ops.core.labels import BUILDING, GROUND
from semplan_ops.route.aco import Route, solve_route
from semplan_ops.route.energy import EnergyGraph, EnergyModel, build_energy_graph
from semplan_ops.core.params import CameraParams, RouteParams
from semplan_ops.safety.shell import dsm_footprint, grow_dsm
from semplan_ops.core.errors import InfeasiblePlanError
from semplan_ops.route.rows import ROUTE_TABLE_COLUMNS, home_legs, leg_starts


@dataclass(frozen=True)
class Sorties:
    """Units of the tour in flight order and their split into sorties.

    entry (K,), exit (K,) int64: graph nodes where unit k is entered and left (equal for a point view);
    start (S,), stop (S,) int64: sortie s flies units start[s] .. stop[s] (inclusive), consecutive;
    energy_j (S,): energy of each sortie incl. home legs and photo stops, J; capacity_j: usable battery, J.
    """

    entry: np.ndarray
    exit: np.ndarray
    start: np.ndarray
    stop: np.ndarray
    energy_j: np.ndarray
    capacity_j: float

    @property
    def n_sorties(self) -> int:
        return len(self.start)


def tour_units(graph: EnergyGraph, node_order) -> tuple[np.ndarray, np.ndarray]:
    """(entry (K,), exit (K,)) graph nodes of the tour's units in flight order, home excluded."""
    t = np.asarray(node_order, dtype=np.int64)
    entry, exit_ = [], []
    k = 1
    while k < len(t):
        node = t[k]
        partner = graph.node_partner[node]
        if partner >= 0:
            if k + 1 >= len(t) or t[k + 1] != partner:
                raise InfeasiblePlanError(f"tour splits the flight strip {graph.node_strip[node]}")
            entry.append(node)
            exit_.append(partner)
            k += 2
        else:
            entry.append(node)
            exit_.append(node)
            k += 1
    return np.asarray(entry, dtype=np.int64), np.asarray(exit_, dtype=np.int64)


def _unit_internal(graph: EnergyGraph, entry, exit_) -> np.ndarray:
    """Energy (J) inside each unit: strip legs in the direction flown plus its photo stops (none for a
    strip flown on the move)."""
    e = np.full(len(entry), graph.photo_energy_j)
    strip = graph.node_partner[entry] >= 0
    if np.any(strip):
        s = np.searchsorted(graph.strip_ids, graph.node_strip[entry[strip]])
        forward = graph.strip_nodes[s, 0] == entry[strip]
        e[strip] = (np.where(forward, graph.strip_cost[s, 0], graph.strip_cost[s, 1])
                    + graph.strip_stops[s] * graph.photo_energy_j)
    return e


def plan_sorties(graph: EnergyGraph, route: Route, params: RouteParams = RouteParams()) -> Sorties:
    """Split the tour into battery sorties with minimum total energy (dynamic programming, O(K^2)).

    Sortie over units a..b costs home -> entry[a] + internal legs + transits + exit[b] -> home (J);
    each must be <= usable_battery_fraction x battery_wh x 3600. Raises InfeasiblePlanError naming
    `[route] battery_wh` / `usable_battery_fraction` if some unit cannot be flown even alone.
    """
    entry, exit_ = tour_units(graph, route.node_order)
    cap = params.usable_battery_j
    k = len(entry)
    internal = _unit_internal(graph, entry, exit_)
    transit = graph.leg_costs(exit_[:-1], entry[1:])
    out = graph.leg_costs(np.zeros_like(entry), entry)
    back = graph.leg_costs(exit_, np.zeros_like(exit_))
    p_int = np.r_[0.0, np.cumsum(internal)]
    p_tr = np.r_[0.0, np.cumsum(transit)]
    alone = out + internal + back
    worst = int(np.argmax(alone))
    if alone[worst] > cap:
        view = graph.node_view_ids[entry[worst]]
        raise InfeasiblePlanError(
            f"[route] battery_wh = {params.battery_wh} Wh x usable_battery_fraction = "
            f"{params.usable_battery_fraction}: usable {cap / 3600:.1f} Wh is less than the cheapest out-and-back "
            f"to view {view} ({alone[worst] / 3600:.1f} Wh); use a larger battery or fraction, or split that strip")
    best = np.full(k + 1, np.inf)
    best[0] = 0.0
    prev = np.zeros(k + 1, dtype=np.int64)
    for b in range(k):
        a = np.arange(b + 1)
        e = out[a] + (p_int[b + 1] - p_int[a]) + (p_tr[b] - p_tr[a]) + back[b]
        total = np.where(e <= cap, best[a] + e, np.inf)
        j = int(np.argmin(total))
        best[b + 1], prev[b + 1] = total[j], j
    stops = []
    b = k
    while b > 0:
        stops.append((prev[b], b - 1))
        b = prev[b]
    start = np.array([s for s, _ in reversed(stops)], dtype=np.int64)
    stop = np.array([e for _, e in reversed(stops)], dtype=np.int64)
    energy = out[start] + (p_int[stop + 1] - p_int[start]) + (p_tr[stop] - p_tr[start]) + back[stop]
    return Sorties(entry=entry, exit=exit_, start=start, stop=stop, energy_j=energy, capacity_j=cap)


def _unit_views(graph: EnergyGraph, entry: int) -> np.ndarray:
    """View ids of one unit in flight order (a strip reversed when entered at its last end)."""
    if graph.node_partner[entry] < 0:
        return graph.node_view_ids[entry:entry + 1]
    s = int(np.searchsorted(graph.strip_ids, graph.node_strip[entry]))
    views = graph.strip_view_ids[graph.strip_offsets[s]:graph.strip_offsets[s + 1]]
    return views if graph.strip_nodes[s, 0] == entry else views[::-1]


def route_table(graph: EnergyGraph, sorties: Sorties, model: EnergyModel) -> pd.DataFrame:
    """The flight order as the internal route table: the `route.parquet` columns (LOCAL x, y, z; the
    exporter adds the origin) plus capture and strip_id (ROUTE_TABLE_COLUMNS).

    One row per photo (view_id >= 0) and per transit waypoint (view_id = -1: the take-off point above
    home, detour corners, and home itself at the end of each sortie, so a sortie's leg_energy_j sums
    to its energy). leg_energy_j (J) is the energy of the leg arriving at the row from the previous row
    (from home for a sortie's first row), legs inside a strip at its strip speed, plus the photo stop on
    photo rows taken at a stop and the settle hold on the first and last photo of a strip flown on the move. Transit rows carry the camera angles of the next photo (of the last photo
    on the way home), capture "stop" and strip_id -1. speed_m_s: speed of the leg arriving at the row
    (the strip speed between two views of one strip, the survey speed otherwise). sortie is 1-based.
    """
    row_of = pd.Index(graph.view_ids)
    strip_of_view = np.full(len(graph.view_ids), -1, dtype=np.int64)
    speed_of_strip = {}
    for k, sid in enumerate(graph.strip_ids):
        views = graph.strip_view_ids[graph.strip_offsets[k]:graph.strip_offsets[k + 1]]
        strip_of_view[row_of.get_indexer(views)] = sid
        speed_of_strip[int(sid)] = float(graph.strip_speed[k])
    vid_parts, xyz_parts, sortie_parts, photo_parts, speed_parts = [], [], [], [], []
    for s in range(sorties.n_sorties):
        units = range(sorties.start[s], sorties.stop[s] + 1)
        seq = [np.array([-1])]
        for u in units:
            seq.append(_unit_views(graph, sorties.entry[u]))
        seq.append(np.array([-1]))
        flat = np.concatenate(seq).astype(np.int64)
        pts, ids, photo, speed = [], [], [], []
        for a, b in zip(flat[:-1], flat[1:]):
            mid = graph.detour(int(a), int(b))
            sa = strip_of_view[row_of.get_loc(int(a))] if a >= 0 else -1
            sb = strip_of_view[row_of.get_loc(int(b))] if b >= 0 else -1
            v = speed_of_strip[int(sa)] if sa >= 0 and sa == sb else model.speed_m_s
            pts.append(mid)
            ids.append(np.full(len(mid), -1))
            photo.append(np.zeros(len(mid), dtype=bool))
            end = graph.home if b < 0 else graph.view_xyz[row_of.get_loc(int(b))]
            pts.append(end[None])
            ids.append(np.array([b]))
            photo.append(np.array([b >= 0]))
            speed.append(np.full(len(mid) + 1, v))
        vid_parts.append(np.concatenate(ids))
        xyz_parts.append(np.vstack(pts))
        photo_parts.append(np.concatenate(photo))
        speed_parts.append(np.concatenate(speed))
        sortie_parts.append(np.full(len(vid_parts[-1]), s + 1))
    vid = np.concatenate(vid_parts)
    xyz = np.vstack(xyz_parts)
    sortie = np.concatenate(sortie_parts)
    photo = np.concatenate(photo_parts)
    rows_all = row_of.get_indexer(vid)
    on_move = photo & graph.view_on_move[np.maximum(rows_all, 0)]
    prev = leg_starts(xyz, sortie, graph.home)
    speed = np.concatenate(speed_parts)
    # Settle holds at both ends of a strip flown on the move (in the graph's strip cost): charged on the
    # rows of its first and last photo.
    # (transit rows of a detour inside a strip do not split it).
    at = np.flatnonzero(photo)
    sid_photo = np.where(on_move[at], strip_of_view[rows_all[at]], -1)
    ends = np.zeros(len(vid))
    ends[at] = ((sid_photo >= 0) & (np.r_[-2, sid_photo[:-1]] != sid_photo)).astype(np.float64) \
        + ((sid_photo >= 0) & (np.r_[sid_photo[1:], -2] != sid_photo))
    leg = (model.leg_energy(prev, xyz, speed) + np.where(photo & ~on_move, graph.photo_energy_j, 0.0)
           + graph.settle_energy_j * ends)
    pitch = np.full(len(vid), np.nan)
    yaw = np.full(len(vid), np.nan)
    rows = row_of.get_indexer(vid[photo])
    pitch[photo] = graph.view_pitch_deg[rows]
    yaw[photo] = graph.view_yaw_deg[rows]
    angles = pd.DataFrame({"pitch_deg": pitch, "yaw_deg": yaw, "sortie": sortie})
    angles[["pitch_deg", "yaw_deg"]] = angles.groupby("sortie")[["pitch_deg", "yaw_deg"]].transform(
        lambda c: c.bfill().ffill())
    return pd.DataFrame({
        "order": np.arange(len(vid), dtype=np.int64), "view_id": vid, "x": xyz[:, 0], "y": xyz[:, 1],
        "z": xyz[:, 2], "pitch_deg": angles["pitch_deg"].to_numpy(), "yaw_deg": angles["yaw_deg"].to_numpy(),
        "sortie": sortie.astype(np.int64), "leg_energy_j": leg,
        "capture": np.where(on_move, "distance", "stop").astype(object),
        "strip_id": np.where(photo, strip_of_view[np.maximum(rows_all, 0)], -1).astype(np.int64),
        "speed_m_s": speed,
    })[list(ROUTE_TABLE_COLUMNS)]


def route_summary(table: pd.DataFrame, home, model: EnergyModel) -> dict:
    """Plan figures of a route table: energy_wh, battery_pct (of one battery, as the paper reports),
    n_sorties, n_images, path_length_m (everything flown, home legs included), sortie_energy_wh list."""
    xyz = table[["x", "y", "z"]].to_numpy(np.float64)
    prev = leg_starts(xyz, table["sortie"].to_numpy(), home)
    energy = float(table["leg_energy_j"].sum())
    per = table.groupby("sortie")["leg_energy_j"].sum() / 3600.0
    return {
        "energy_wh": energy / 3600.0,
        "battery_pct": float(model.battery_percent(energy)),
        "n_sorties": int(table["sortie"].nunique()),
        "n_images": int((table["view_id"] >= 0).sum()),
        "path_length_m": float(np.linalg.norm(xyz - prev, axis=1).sum()),
        "sortie_energy_wh": [float(x) for x in per.to_numpy()],
    }


def home_point(vertices, faces, face_labels, shell, takeoff=(), origin=(0.0, 0.0, 0.0),
               open_radius_m: float = 5.0) -> np.ndarray:
    """The home (take-off) point (3,) LOCAL m.

    takeoff: `[site] takeoff` in the input frame, (x, y) or (x, y, z); a 2-D point takes the height of the
    safety shell's top surface there. Empty: the lowest ground point nearest the site centre — the
    centroid of a ground face (label 1) nearest the centre of the mesh's XY extent whose shell column
    within open_radius_m is no higher than the face itself (open ground, not under a roof or canopy).
    vertices (V, 3), faces (F, 3), face_labels (F,) planner codes; shell: `DSMShell`.
    Raises InfeasiblePlanError naming `[site] takeoff` when no such point exists.
    """
    origin = np.asarray(origin, dtype=np.float64)
    elev = shell.elevation
    d = shell.cell_size

    def cell(xy):
        ij = np.floor((xy - shell.origin_xy) / d).astype(np.int64)
        return np.clip(ij[..., 0], 0, elev.shape[0] - 1), np.clip(ij[..., 1], 0, elev.shape[1] - 1)

    if len(takeoff):
        p = np.asarray(takeoff, dtype=np.float64)
        xy = p[:2] - origin[:2]
        if len(p) == 3:
            return np.array([xy[0], xy[1], p[2] - origin[2]])
        centroids = face_centroids(vertices, faces)
        near = np.linalg.norm(centroids[:, :2] - xy, axis=1) < max(d, 1.0)
        if near.any() and (np.asarray(face_labels)[near] == BUILDING).any():
            raise InfeasiblePlanError(f"[site] takeoff = {list(takeoff)}: lies on a building (its roof or wall); "
                             "give a take-off point on open ground")
        i, j = cell(xy)
        return np.array([xy[0], xy[1], float(elev[i, j])])
    labels = np.asarray(face_labels)
    centroids_all = face_centroids(vertices, faces)
    # Open ground first; on cramped or poorly classified sites relax to any non-building surface and to
    # a smaller open radius before giving up.
    candidates = None
    for allowed in (labels == GROUND, labels != BUILDING):
        for radius in (open_radius_m, open_radius_m / 2.5, 0.0):
            if not allowed.any():
                continue
            centroids = centroids_all[allowed]
            r = max(0, int(np.ceil(radius / d)))
            # centre-to-centre within r cells (cell units, exact integers)
            top = grow_dsm(elev, dsm_footprint(float(r), 1.0, slack_cells=0, reach_cells=r), edge="nearest")
            i, j = cell(centroids[:, :2])
            open_ground = top[i, j] <= centroids[:, 2] + 0.5
            if open_ground.any():
                candidates = centroids[open_ground]
                break
        if candidates is not None:
            break
    if candidates is None:
        raise InfeasiblePlanError("[site] takeoff: no open, non-building surface found to take off from; set "
                         "takeoff = [x, y] (input frame) in the site's site.toml")
    lo, hi = np.asarray(vertices).min(axis=0), np.asarray(vertices).max(axis=0)
    centre = (lo[:2] + hi[:2]) / 2
    return candidates[int(np.argmin(np.linalg.norm(candidates[:, :2] - centre, axis=1)))].copy()


@dataclass(frozen=True)
class PlannedRoute:
    """A routed set of views: the energy graph, the tour, its sorties, the route table and its summary."""

    graph: EnergyGraph
    tour: Route
    sorties: Sorties
    table: pd.DataFrame
    summary: dict


def route_views(views: pd.DataFrame, collider, home, d_safe: float, params: RouteParams = RouteParams(),
                camera: CameraParams = CameraParams()) -> PlannedRoute:
    """Route a final viewpoint table (internal schema, LOCAL) from home with the §3.6 machinery: energy
    graph with safe detours, the configured solver, battery sorties. Used for the baselines, which are
    routed exactly like the plan."""
    model = EnergyModel.from_params(params)
    graph = build_energy_graph(views, collider, d_safe, model, home, camera, neighbours=params.graph_neighbours,
                               dense_max_nodes=params.dense_graph_max_nodes)
    tour = solve_route(graph, params)
    sorties = plan_sorties(graph, tour, params)
    table = route_table(graph, sorties, model)
    return PlannedRoute(graph, tour, sorties, table, route_summary(table, graph.home, model))


def shell_violations(route: pd.DataFrame, home, collider, d_safe: float) -> dict:
    """Where a route comes within d_safe (m) of the safety shell (`ShellCollider`): photo views (view_id
    >= 0) whose clearance is below d_safe, and legs (`home_legs` excepted) that pass closer.

    route: route table (order, view_id, x, y, z, sortie); home (3,). Returns min_view_clearance_m
    (inf without photos), views_too_close (view_id array), legs_too_close (route `order` of the row each
    such leg arrives at).
    """
    photos = route[route["view_id"] >= 0]
    clearance = collider.clearance(photos[["x", "y", "z"]].to_numpy(np.float64))
    b = route[["x", "y", "z"]].to_numpy(np.float64)
    a = leg_starts(b, route["sortie"].to_numpy(), home)
    flown = ~home_legs(route["sortie"].to_numpy())
    blocked = collider.segments_blocked(a[flown], b[flown], d_safe)
    return {"min_view_clearance_m": float(clearance.min()) if len(clearance) else float("inf"),
            "views_too_close": photos["view_id"].to_numpy()[clearance < d_safe - 1e-6],
            "legs_too_close": route["order"].to_numpy()[flown][blocked]}
