"""Polyfit's face selection (§3.4.1): data fitting / model complexity / point coverage terms per
candidate face and the binary program with the "0 or 2 faces per edge" constraints, solved exactly by
HiGHS (`scipy.optimize.milp`).
"""

from __future__ import annotations

import numpy as np
import shapely
from scipy import sparse
from scipy.optimize import Bounds, LinearConstraint, milp

from semplan_ops.core.geometry import triangles_in_convex_polygons
from semplan_ops.core.params import TargetParams
from semplan_ops.targets.polyfit.arrangement import Candidates
from semplan_ops.targets.outlines import alpha_triangles
from semplan_ops.targets.polyfit.planes import Planes


def face_terms(cand: Candidates, points: np.ndarray, planes: Planes, alpha_radius: float):
    """Per candidate face: support points projecting inside it (N,) int, face area (N,) m^2 and the
    area of its plane's support alpha shape (circumradius <= alpha_radius, m) inside it (N,) m^2."""
    n_faces = len(cand.face_plane)
    count = np.zeros(n_faces, dtype=np.int64)
    area = np.zeros(n_faces)
    covered = np.zeros(n_faces)
    for i in range(len(planes)):
        fids = np.flatnonzero(cand.face_plane == i)
        if len(fids) == 0:
            continue
        o, e1, e2 = cand.frames[i]
        rel = points[planes.support[i]] - o
        uv = np.stack([rel @ e1, rel @ e2], axis=1)
        polys = np.array([shapely.Polygon(cand.face_poly2d[f]) for f in fids], dtype=object)
        area[fids] = shapely.area(polys)
        tree = shapely.STRtree(polys)
        hit = tree.query(shapely.points(uv), predicate="within")
        count[fids] = np.bincount(hit[1], minlength=len(fids))
        # the alpha shape's Delaunay cells do not overlap: its area in a face is the sum of theirs
        covered[fids] = triangles_in_convex_polygons(alpha_triangles(uv, alpha_radius),
                                                     [cand.face_poly2d[f] for f in fids])
    return count, area, covered


def _drop_dangling(cand: Candidates) -> np.ndarray:
    """Faces that can be selected: a face with an edge no other face shares can never be in a closed
    surface (0 or 2 faces per edge); removing it may leave further such faces, so iterate."""
    alive = np.ones(len(cand.face_plane), dtype=bool)
    edge_items = list(cand.edge_faces.values())
    changed = True
    while changed:
        changed = False
        for fl in edge_items:
            live = [f for f in fl if alive[f]]
            if len(live) == 1:
                alive[live[0]] = False
                changed = True
    return alive


def select_faces(cand: Candidates, count: np.ndarray, area: np.ndarray, covered: np.ndarray,
                 n_points: int, box_area: float, params: TargetParams):
    """Binary program of Nan & Wonka: minimise lambda_f E_f + lambda_m E_m + lambda_c E_c subject to
    sum of selected faces at each edge in {0, 2}; sharp-edge indicators s_e >= x_f + x_g - 1 for faces of
    different planes at an edge. HiGHS stops at `milp_node_limit` nodes (its best solution is used:
    deterministic) or at `milp_time_limit_s` (a safety net; its solution is discarded). Returns (selected
    (N,) bool, info dict with milp_vars, milp_constraints, milp_status (`milp_outcome`), milp_nodes,
    objective)."""
    n_faces = len(cand.face_plane)
    alive = _drop_dangling(cand)
    fmap = np.full(n_faces, -1, dtype=np.int64)
    live = np.flatnonzero(alive)
    fmap[live] = np.arange(len(live))
    edges = []
    for fl in cand.edge_faces.values():
        lf = [int(fmap[f]) for f in fl if alive[f]]
        if len(lf) >= 2:
            edges.append(lf)
    info = {"milp_vars": 0, "milp_constraints": 0, "milp_status": "empty", "milp_nodes": 0, "objective": 0.0}
    if not len(live) or not edges:
        return np.zeros(n_faces, dtype=bool), info
    nx = len(live)
    plane_of = cand.face_plane[live]
    sharp_edges = [e for e in edges if len(set(plane_of[e].tolist())) > 1]
    ny, ns = len(edges), len(sharp_edges)
    n_var = nx + ny + ns
    c = np.zeros(n_var)
    c[:nx] = (-params.lambda_fitting * count[live] / max(n_points, 1)
              + params.lambda_coverage * np.maximum(area[live] - covered[live], 0.0) / box_area)
    # normalised by all edges of the arrangement, as in Nan & Wonka's implementation
    c[nx + ny:] = params.lambda_complexity / max(len(cand.edge_faces), 1)
    rows, cols, vals = [], [], []
    for r, e in enumerate(edges):
        rows += [r] * (len(e) + 1)
        cols += e + [nx + r]
        vals += [1.0] * len(e) + [-2.0]
    a_eq = sparse.csr_matrix((vals, (rows, cols)), shape=(ny, n_var))
    rows, cols, vals = [], [], []
    r = 0
    for k, e in enumerate(sharp_edges):
        for a in range(len(e)):
            for b in range(a + 1, len(e)):
                if plane_of[e[a]] == plane_of[e[b]]:
                    continue
                rows += [r, r, r]
                cols += [e[a], e[b], nx + ny + k]
                vals += [1.0, 1.0, -1.0]
                r += 1
    constraints = [LinearConstraint(a_eq, 0, 0)]
    if r:
        constraints.append(LinearConstraint(sparse.csr_matrix((vals, (rows, cols)), shape=(r, n_var)), -np.inf, 1))
    res = milp(c, integrality=np.ones(n_var), bounds=Bounds(0, 1), constraints=constraints,
               options={"time_limit": params.milp_time_limit_s, "node_limit": params.milp_node_limit})
    status = milp_outcome(res.status, res.message)
    info.update(milp_vars=int(n_var), milp_constraints=int(ny + r), milp_status=status,
                milp_nodes=int(getattr(res, "mip_node_count", 0) or 0))
    selected = np.zeros(n_faces, dtype=bool)
    # At the time limit the incumbent depends on the machine's speed and load: it is not used, so the
    # outcome is the same on every run (the building falls back to its 2.5D model, see model.choose_model).
    if res.x is not None and status != "time limit":
        info["objective"] = float(res.fun)
        selected[live] = res.x[:nx] > 0.5
    return selected, info


def milp_outcome(status: int, message: str) -> str:
    """Name of a `scipy.optimize.milp` outcome: "optimal"; "node limit" (HiGHS stopped after
    `milp_node_limit` branch-and-bound nodes with its best solution: the same on every run); "time limit"
    (stopped by `milp_time_limit_s`: machine-dependent); else "status <n>: <message>"."""
    if status == 0:
        return "optimal"
    if status == 1 and "time limit" in message.lower():
        return "time limit"
    # HiGHS's node limit is reported as its solution-limit status (16), which scipy does not name
    if "solution limit" in message.lower() or "node limit" in message.lower():
        return "node limit"
    return f"status {status}: {message}"
