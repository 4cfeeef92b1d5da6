"""The route table's columns and its row tests (DESIGN.md `route.parquet`): which rows open and close a
sortie, which is the landing at home, where each leg starts. Plain numpy, so the exporter and the
mission writers read them without importing the route solver (numba)."""

from __future__ import annotations

import numpy as np

#: route.parquet columns, in order (DESIGN.md output contract).
ROUTE_COLUMNS = ("order", "view_id", "x", "y", "z", "pitch_deg", "yaw_deg", "sortie", "leg_energy_j")
#: The internal aco_route table adds, per row: capture ("stop" | "distance"), strip_id (-1 off strips) and
#: speed_m_s (of the leg arriving at the row: the strip speed inside a strip, else the survey speed).
#: A run of consecutive rows with capture "distance" and one strip_id is one distance-triggered strip.
ROUTE_TABLE_COLUMNS = (*ROUTE_COLUMNS, "capture", "strip_id", "speed_m_s")


def sortie_ends(sortie: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(first (N,) bool, last (N,) bool): rows that open / close their sortie. sortie (N,) per route row,
    in flight order (consecutive rows of one sortie)."""
    sortie = np.asarray(sortie)
    change = sortie[1:] != sortie[:-1]
    return np.r_[True, change], np.r_[change, True]


#: A sortie's last row closer than this (m, 3D) to home is its landing at home (`landing_rows`).
HOME_TOLERANCE_M = 0.5


def landing_rows(xyz: np.ndarray, sortie: np.ndarray, home) -> np.ndarray:
    """The one "row at home" test: (N,) bool, True for a sortie's last row (`sortie_ends`) lying within
    HOME_TOLERANCE_M of home. A `route_table` closes every sortie there; mission export replaces these
    rows by a land at home, and a hand-made table whose sorties end elsewhere keeps all its rows.
    xyz (N, 3) row positions in flight order, sortie (N,) per row, home (3,)."""
    xyz = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
    near = np.linalg.norm(xyz - np.asarray(home, dtype=np.float64), axis=1) < HOME_TOLERANCE_M
    return near & sortie_ends(sortie)[1]


def home_legs(sortie: np.ndarray) -> np.ndarray:
    """The one definition of home legs: (N,) bool, True where the leg arriving at a route row is a vertical
    take-off or landing at home, i.e. the row is its sortie's first (the leg climbs from home to the
    take-off point above it) or last (the leg lands on home). A route table (`route_table`) opens every
    sortie at the take-off point and closes it at home, so these are exactly the legs in home's column;
    everything else is en route. sortie (N,) per row, in flight order. The rows where the drone is at home
    (mission export replaces them by a land at home) are the `landing_rows`."""
    first, last = sortie_ends(sortie)
    return first | last


def leg_starts(xyz: np.ndarray, sortie: np.ndarray, home) -> np.ndarray:
    """Start point (N, 3) of the leg arriving at each route row: the previous row of its sortie, or home
    for a sortie's first row. xyz (N, 3) row positions, sortie (N,) sortie of each row, home (3,)."""
    prev = np.vstack([np.asarray(home, dtype=np.float64)[None], xyz[:-1]])
    prev[sortie_ends(sortie)[0]] = home
    return prev
