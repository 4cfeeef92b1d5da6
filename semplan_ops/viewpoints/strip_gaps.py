"""Views taken on the terrain sweeps' own lines (issue 16): candidates for point targets and coverage
holes at the gaps between consecutive photos of a strip flown on the move, and the cut that lets the
route fly such a view without a detour.

A lone tree's crown sides (point targets, Eq. 7) and the closure's hole patches otherwise get views on
their own normals, visited as a separate tour of stops (campus site, seed 31: 53 hops of 23.5 m, 17 % of
the path). A sweep at the ground distance passes within reach of most of them: a pose halfway between two
of its photos, aimed at the target, sees the same sides nearer and more obliquely (its pair terms are of
the same size: w2 larger, cos(theta) smaller), and the drone flies through it anyway. When such a view is
chosen, `cut_strips_at_stops` cuts the strip at that gap: the route flies the first piece, stops for the
view on the strip's line and flies on with the second piece, the same distance as the whole strip.

Tables are the internal viewpoint table (`columns.VIEW_COLUMNS`), coordinates LOCAL metres.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from scipy.spatial import cKDTree

from semplan_ops.core.params import CameraParams
from semplan_ops.viewpoints.camera import pitch_yaw_from_direction
from semplan_ops.viewpoints.columns import CAPTURE_DISTANCE, ON_STRIP_COLUMN, strip_capture

#: Candidates stand within this x the target's class distance of it (the views of a strip at the ground
#: distance over a crown side; farther ones lose w2 and GSD).
REACH_FACTOR = 1.2
#: ... and see the target at most acos(0.3) ~ 73 deg off its normal (cos(theta) weighs every pair term).
MIN_COS = 0.3
#: A stop within this of the segment between two consecutive photos of a strip stands on its line, m: the
#: safety step may have moved it a little, and flying through it costs 2 e^2 / g more than the gap g
#: (0.3 m for e = 1 m on a 6.5 m gap).
ON_LINE_TOL_M = 1.0
#: Gaps tested per stop, nearest midpoints first (a gap left by a dropped photo is twice as long, so its
#: midpoint may be farther than the next gap's).
_GAPS_PER_STOP = 4


def strip_gaps(views: pd.DataFrame, classes) -> dict:
    """Midpoints of consecutive photos of the strips flown on the move (capture "distance") whose class is
    in `classes`. Returns dict positions (G, 3) m, strip_id (G,) int64, order (G,) int64: the strip_order
    of the photo before the gap, start (G, 3) and end (G, 3): the photos either side. A table without
    capture / strip columns has none (all its photos are stops)."""
    if not {"capture", "class", "strip_id", "strip_order"} <= set(views.columns):
        return {"positions": np.zeros((0, 3)), "strip_id": np.zeros(0, np.int64), "order": np.zeros(0, np.int64),
                "start": np.zeros((0, 3)), "end": np.zeros((0, 3))}
    v = views[(views["capture"] == CAPTURE_DISTANCE) & views["class"].isin(list(classes)) & (views["strip_id"] >= 0)]
    v = v.sort_values(["strip_id", "strip_order"], kind="stable")
    xyz = v[["x", "y", "z"]].to_numpy(np.float64)
    sid = v["strip_id"].to_numpy(np.int64)
    same = sid[1:] == sid[:-1]
    start, end = xyz[:-1][same], xyz[1:][same]
    return {"positions": 0.5 * (start + end), "strip_id": sid[:-1][same],
            "order": v["strip_order"].to_numpy(np.int64)[:-1][same], "start": start, "end": end}


def on_segments(points, start, end, tol_m: float = ON_LINE_TOL_M) -> np.ndarray:
    """For points (N, 3) and K candidate segments each (start, end (N, K, 3)): the first k whose segment
    the point stands on -- within tol_m of it, its foot strictly between the ends -- else -1. (N,) int64."""
    q = np.asarray(points, dtype=np.float64)[:, None, :]
    ab = end - start
    with np.errstate(invalid="ignore", divide="ignore"):
        t = np.einsum("nkj,nkj->nk", q - start, ab) / np.einsum("nkj,nkj->nk", ab, ab)
    dist = np.linalg.norm(start + t[..., None] * ab - q, axis=2)
    ok = (t > 0.0) & (t < 1.0) & (dist <= tol_m)
    return np.where(ok.any(axis=1), np.argmax(ok, axis=1), -1).astype(np.int64)


def gap_candidates(aim, normals, distance_m, d_max, gaps: np.ndarray, per_target: int,
                   camera: CameraParams = CameraParams()) -> dict:
    """Candidate views at strip gaps for targets: for each target i (aim point (P, 3) m, unit normal
    (P, 3), class distance distance_m (P,) m) the gaps within REACH_FACTOR x distance_m of it that see
    it at cos(theta) >= MIN_COS, best first by
    (1 - d / d_max) cos(theta) (Smith et al.'s w2 and cosine of one view), at most per_target of them,
    aimed at the target and within the gimbal pitch range. d_max (P,) m; gaps (G, 3) m.
    Returns dict positions (C, 3), pitch_deg (C,), yaw_deg (C,), target (C,) index into the targets,
    distance_m (C,) from the view to its target."""
    aim = np.asarray(aim, dtype=np.float64).reshape(-1, 3)
    normals = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    gaps = np.asarray(gaps, dtype=np.float64).reshape(-1, 3)
    empty = {"positions": np.zeros((0, 3)), "pitch_deg": np.zeros(0), "yaw_deg": np.zeros(0),
             "target": np.zeros(0, np.int64), "distance_m": np.zeros(0)}
    if per_target <= 0 or not len(aim) or not len(gaps):
        return empty
    reach = REACH_FACTOR * np.broadcast_to(np.asarray(distance_m, dtype=np.float64), (len(aim),))
    dmax = np.broadcast_to(np.asarray(d_max, dtype=np.float64), (len(aim),))
    near = cKDTree(gaps).query_ball_point(aim, reach)
    target = np.repeat(np.arange(len(aim)), [len(g) for g in near])
    if not len(target):
        return empty
    gap = np.concatenate([np.asarray(g, dtype=np.int64) for g in near])
    rel = gaps[gap] - aim[target]
    dist = np.linalg.norm(rel, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        cos = np.einsum("ij,ij->i", rel, normals[target]) / dist
    ok = (dist > 0) & (cos >= MIN_COS)
    target, gap, dist, cos = target[ok], gap[ok], dist[ok], cos[ok]
    score = (1.0 - np.minimum(dist / dmax[target], 1.0)) * cos
    order = np.lexsort((-score, target))
    target, gap, dist = target[order], gap[order], dist[order]
    start = np.searchsorted(target, target)
    keep = np.arange(len(target)) - start < per_target
    target, gap, dist = target[keep], gap[keep], dist[keep]
    pitch, yaw = pitch_yaw_from_direction(aim[target] - gaps[gap])
    ok = (pitch >= camera.gimbal_pitch_min_deg) & (pitch <= camera.gimbal_pitch_max_deg)
    return {"positions": gaps[gap[ok]], "pitch_deg": pitch[ok], "yaw_deg": yaw[ok], "target": target[ok],
            "distance_m": dist[ok]}


def cut_strips_at_stops(views: pd.DataFrame, tol_m: float = ON_LINE_TOL_M) -> pd.DataFrame:
    """Cut each strip flown on the move at the gaps where a stop view stands (`on_segments`: on the
    segment between the two photos, e.g. at its midpoint, where `gap_candidates` puts them, or anywhere
    along a gap that a dropped photo left): the photos after a cut form a new strip (new strip_id,
    strip_order from 0); a piece of one photo is a stop (`columns.strip_capture`). The stop's ON_STRIP_COLUMN names the piece before it, so
    the route counts it in that strip's flight-order group. Every other row is unchanged.

    views: internal viewpoint table (without capture / strip columns nothing is cut). Returns a new table
    (same row order) with ON_STRIP_COLUMN (int64, -1 off the strips' lines); attrs n_cut_strips, n_cuts,
    n_stops_on_strips.
    """
    out = views.copy()
    out[ON_STRIP_COLUMN] = np.int64(-1)
    out.attrs.update(n_cut_strips=0, n_cuts=0, n_stops_on_strips=0)
    if not len(out):
        return out
    gaps = strip_gaps(out, out["class"].unique() if "class" in out.columns else ())
    stops = np.flatnonzero(out["strip_id"].to_numpy(np.int64) < 0)
    if not len(gaps["positions"]) or not len(stops):
        return out
    q = out[["x", "y", "z"]].to_numpy(np.float64)[stops]
    k = min(_GAPS_PER_STOP, len(gaps["positions"]))
    near = cKDTree(gaps["positions"]).query(q, k=k)[1].reshape(len(q), k)
    pick = on_segments(q, gaps["start"][near], gaps["end"][near], tol_m)
    on = pick >= 0
    stops, g = stops[on], near[on, pick[on]]
    if not len(stops):
        return out
    cut_sid, cut_order = gaps["strip_id"][g], gaps["order"][g]
    cuts = np.unique(np.column_stack([cut_sid, cut_order]), axis=0)
    sid = out["strip_id"].to_numpy(np.int64).copy()
    order = out["strip_order"].to_numpy(np.int64).copy()
    next_id = int(sid.max()) + 1
    new_id_of = {}
    for s in np.unique(cuts[:, 0]):
        at = np.sort(cuts[cuts[:, 0] == s, 1])
        rows = np.flatnonzero(sid == s)
        piece = np.searchsorted(at, order[rows], side="left")
        ids = np.r_[s, np.arange(next_id, next_id + len(at))]
        next_id += len(at)
        first = np.full(len(ids), np.iinfo(np.int64).max)
        np.minimum.at(first, piece, order[rows])
        for k, o in enumerate(at):
            new_id_of[(int(s), int(o))] = int(ids[k])
        sid[rows] = ids[piece]
        order[rows] = order[rows] - first[piece]
    changed = np.isin(out["strip_id"].to_numpy(np.int64), cuts[:, 0])
    out["strip_id"] = sid
    out["strip_order"] = order
    capture = out["capture"].to_numpy(dtype=object).copy()
    fixed = strip_capture(sid, out["pitch_deg"].to_numpy(np.float64), out["yaw_deg"].to_numpy(np.float64))
    capture[changed] = fixed[changed]
    out["capture"] = capture
    on_strip = out[ON_STRIP_COLUMN].to_numpy(np.int64).copy()
    on_strip[stops] = [new_id_of[(int(s), int(o))] for s, o in zip(cut_sid, cut_order)]
    out[ON_STRIP_COLUMN] = on_strip
    out.attrs.update(n_cut_strips=int(len(np.unique(cuts[:, 0]))), n_cuts=int(len(cuts)),
                     n_stops_on_strips=int(len(stops)))
    return out
