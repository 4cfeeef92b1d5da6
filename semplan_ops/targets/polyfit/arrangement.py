"""Polyfit's candidate faces (§3.4.1): the arrangement of the building's planes clipped to its enlarged
bounding box, with vertices shared exactly between the faces of different planes.

Coordinates LOCAL metres; planes n . p + d = 0 with unit n.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass

import numpy as np

from semplan_ops.core.geometry import plane_axes


# Numerical tolerances (not tuning parameters): side-of-line test in the arrangement, vertex snapping.
_SIDE_TOL_M = 1e-7
_SNAP_M = 1e-5


def _plane_frame(n, d, center):
    """(origin, e1, e2) of plane n . p + d = 0: the point of the plane nearest `center` (3,) and the
    plane's in-plane axes (`geometry.plane_axes`, (e1, e2, n) right-handed)."""
    e1, e2 = (a[0] for a in plane_axes(n[None, :]))
    return center - (n @ center + d) * n, e1, e2


def _clip(poly, labels, line, lab, keep_negative):
    """Clip a convex polygon (list of (u, v), outgoing-edge labels) to the side a u + b v + c <= 0
    (keep_negative) or >= 0 of `line`; returns (poly, labels) of the kept part; the new edge is `lab`."""
    a, b, c = line
    sgn = -1.0 if keep_negative else 1.0
    s = [sgn * (a * u + b * v + c) for u, v in poly]
    cls = [1 if x > _SIDE_TOL_M else (-1 if x < -_SIDE_TOL_M else 0) for x in s]
    out, out_lab = [], []
    m = len(poly)
    for k in range(m):
        q = (k + 1) % m
        cp, cq = cls[k], cls[q]
        if cp >= 0:
            out.append(poly[k])
            out_lab.append(lab if (cp == 0 and cq < 0) else labels[k])
            if cp > 0 and cq < 0:
                t = s[k] / (s[k] - s[q])
                out.append((poly[k][0] + t * (poly[q][0] - poly[k][0]), poly[k][1] + t * (poly[q][1] - poly[k][1])))
                out_lab.append(lab)
        elif cq > 0:
            t = s[k] / (s[k] - s[q])
            out.append((poly[k][0] + t * (poly[q][0] - poly[k][0]), poly[k][1] + t * (poly[q][1] - poly[k][1])))
            out_lab.append(labels[k])
    return out, out_lab


def _area2d(poly):
    u = np.array([p[0] for p in poly])
    v = np.array([p[1] for p in poly])
    return 0.5 * float(np.dot(u, np.roll(v, -1)) - np.dot(v, np.roll(u, -1)))


@dataclass
class Candidates:
    """Candidate faces of a plane arrangement.

    vertices (W, 3) LOCAL m (snapped); face_vertices list of (k,) int vertex ids, CCW seen from the
    side the plane normal points to; face_plane (N,) plane index; face_poly2d list of (k, 2) coords in
    the plane frame (frames[i] = origin, e1, e2); edge_faces dict (a, b) with a < b -> list of faces.
    """

    vertices: np.ndarray
    face_vertices: list
    face_plane: np.ndarray
    face_poly2d: list
    frames: list
    edge_faces: dict


def candidate_faces(normal: np.ndarray, offset: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                    max_faces: int | None = None) -> Candidates | None:
    """Arrangement of K planes (normal (K, 3), offset (K,)) clipped to the box [lo, hi] (3,) each, m.

    Each plane's box polygon is split by its intersection line with every other plane. Vertices are
    identified by the three planes (incl. box sides) meeting there, computed once per triple and snapped
    to a 1e-5 m grid so that faces of different planes share their edges exactly. Returns None as soon
    as the face count exceeds max_faces (the caller simplifies rather than waiting for a huge set).
    """
    k_planes = len(offset)
    box_n = np.vstack([-np.eye(3), np.eye(3)])
    box_d = np.concatenate([lo, -hi])
    all_n = np.vstack([normal, box_n])
    all_d = np.concatenate([offset, box_d])
    center = 0.5 * (lo + hi)
    radius = float(np.linalg.norm(hi - lo))
    vid: dict = {}
    vpos: list = []
    triple_cache: dict = {}
    faces_v, faces_p, faces_2d, frames = [], [], [], []

    def vertex_id(i, a, b, uv, frame):
        key = tuple(sorted((i, a, b)))
        if key not in triple_cache:
            mat = all_n[list(key)]
            if len(set(key)) == 3 and abs(np.linalg.det(mat)) > 1e-12:
                p = np.linalg.solve(mat, -all_d[list(key)])
            else:
                p = frame[0] + uv[0] * frame[1] + uv[1] * frame[2]
            triple_cache[key] = p
        p = triple_cache[key]
        snap = tuple(np.round(p / _SNAP_M).astype(np.int64))
        if snap not in vid:
            vid[snap] = len(vpos)
            vpos.append(p)
        return vid[snap]

    for i in range(k_planes):
        frame = _plane_frame(all_n[i], all_d[i], center)
        frames.append(frame)
        o, e1, e2 = frame

        def line_of(j):
            a, b, c = all_n[j] @ e1, all_n[j] @ e2, all_n[j] @ o + all_d[j]
            nrm = np.hypot(a, b)
            return None if nrm < 1e-9 else (a / nrm, b / nrm, c / nrm)

        poly = [(-radius, -radius), (radius, -radius), (radius, radius), (-radius, radius)]
        labels = [-1, -1, -1, -1]
        for j in range(k_planes, k_planes + 6):
            line = line_of(j)
            if line is None:
                continue
            poly, labels = _clip(poly, labels, line, j, keep_negative=True)
            if len(poly) < 3:
                break
        if len(poly) < 3 or _area2d(poly) < 1e-9:
            continue
        cells = [(poly, labels)]
        for j in range(k_planes):
            if j == i:
                continue
            line = line_of(j)
            if line is None:
                continue
            nxt = []
            for cpoly, clab in cells:
                s = [line[0] * u + line[1] * v + line[2] for u, v in cpoly]
                if max(s) > _SIDE_TOL_M and min(s) < -_SIDE_TOL_M:
                    for neg in (True, False):
                        p2, l2 = _clip(cpoly, clab, line, j, keep_negative=neg)
                        if len(p2) >= 3 and _area2d(p2) > 1e-9:
                            nxt.append((p2, l2))
                else:
                    nxt.append((cpoly, clab))
            cells = nxt
        if max_faces is not None and len(faces_v) + len(cells) > max_faces:
            return None
        for cpoly, clab in cells:
            ids = []
            m = len(cpoly)
            for k in range(m):
                v = vertex_id(i, clab[k - 1], clab[k], cpoly[k], frame)
                if not ids or ids[-1] != v:
                    ids.append(v)
            if len(ids) > 1 and ids[0] == ids[-1]:
                ids.pop()
            if len(ids) < 3:
                continue
            faces_v.append(np.array(ids, dtype=np.int64))
            faces_p.append(i)
            faces_2d.append(np.array(cpoly, dtype=np.float64))
    edge_faces: dict = defaultdict(list)
    for f, ids in enumerate(faces_v):
        for a, b in zip(ids, np.roll(ids, -1)):
            edge_faces[(min(a, b), max(a, b))].append(f)
    return Candidates(np.array(vpos).reshape(-1, 3), faces_v, np.array(faces_p, dtype=np.int64),
                      faces_2d, frames, dict(edge_faces))
