"""Assembling a Polyfit model (§3.4.1 clean-up): merge coplanar selected faces, drop collinear vertices,
orient outward, test closure, triangulate.

Coordinates LOCAL metres.
"""

from __future__ import annotations

from collections import defaultdict, deque

import numpy as np
from mapbox_earcut import triangulate_float64
from scipy import sparse
from scipy.sparse.csgraph import connected_components


def _merge_coplanar(face_vertices, face_plane):
    """Merge selected faces of one plane that share edges into one polygon when the union's boundary is
    a single loop (no holes, no pinch vertex); otherwise keep them. Returns (polygons, plane ids)."""
    out_v, out_p = [], []
    for i in np.unique(face_plane):
        fids = np.flatnonzero(face_plane == i)
        owner = {}
        for f in fids:
            ids = face_vertices[f]
            for a, b in zip(ids, np.roll(ids, -1)):
                owner.setdefault((min(a, b), max(a, b)), []).append(f)
        local = {f: k for k, f in enumerate(fids)}
        pr = [(local[fl[0]], local[fl[1]]) for fl in owner.values() if len(fl) == 2]
        if pr:
            pr = np.array(pr)
            g = sparse.coo_matrix((np.ones(len(pr)), (pr[:, 0], pr[:, 1])), shape=(len(fids), len(fids)))
            _, comp = connected_components(g, directed=False)
        else:
            comp = np.arange(len(fids))
        for cc in np.unique(comp):
            members = fids[comp == cc]
            loop = _single_boundary_loop([face_vertices[f] for f in members])
            if loop is None:
                out_v += [face_vertices[f] for f in members]
                out_p += [i] * len(members)
            else:
                out_v.append(loop)
                out_p.append(i)
    return out_v, np.array(out_p, dtype=np.int64)


def _single_boundary_loop(polys):
    if len(polys) == 1:
        return polys[0]
    directed = set()
    for ids in polys:
        directed.update(zip(ids.tolist(), np.roll(ids, -1).tolist()))
    boundary = [(a, b) for a, b in directed if (b, a) not in directed]
    nxt = {}
    for a, b in boundary:
        if a in nxt:
            return None
        nxt[a] = b
    start = boundary[0][0]
    loop = [start]
    while nxt[loop[-1]] != start:
        loop.append(nxt[loop[-1]])
        if len(loop) > len(boundary):
            return None
    return np.array(loop, dtype=np.int64) if len(loop) == len(boundary) else None


def _drop_degree2_vertices(polys):
    """Remove vertices with exactly two incident edges in the whole model: they lie on the line where
    their two faces meet, so dropping them keeps every edge shared by the same two faces."""
    nbr = defaultdict(set)
    for ids in polys:
        for a, b in zip(ids.tolist(), np.roll(ids, -1).tolist()):
            nbr[a].add(b)
            nbr[b].add(a)
    deg2 = {v for v, s in nbr.items() if len(s) == 2}
    return [np.array([v for v in ids.tolist() if v not in deg2], dtype=np.int64) for ids in polys]


def _orient_outward(polys, vertices):
    """Flags (n,) bool: reverse polygon k so that all are consistently oriented (opposite directions on
    each shared edge) with positive enclosed volume per connected shell."""
    owner = defaultdict(list)
    for k, ids in enumerate(polys):
        for a, b in zip(ids.tolist(), np.roll(ids, -1).tolist()):
            owner[(min(a, b), max(a, b))].append((k, a < b))
    flip = np.zeros(len(polys), dtype=bool)
    seen = np.zeros(len(polys), dtype=bool)
    adj = defaultdict(list)
    for items in owner.values():
        if len(items) == 2:
            (f, df), (g, dg) = items
            adj[f].append((g, df == dg))
            adj[g].append((f, df == dg))
    for s in range(len(polys)):
        if seen[s]:
            continue
        shell, queue = [s], deque([s])
        seen[s] = True
        while queue:
            f = queue.popleft()
            for g, same_dir in adj[f]:
                if not seen[g]:
                    seen[g] = True
                    flip[g] = flip[f] ^ same_dir
                    shell.append(g)
                    queue.append(g)
        vol = 0.0
        for k in shell:
            p = vertices[polys[k][::-1] if flip[k] else polys[k]]
            vol += float(np.einsum("ij,ij->i", np.repeat(p[:1], len(p) - 2, 0), np.cross(p[1:-1], p[2:])).sum())
        if vol < 0:
            flip[shell] = ~flip[shell]
    return flip


def _newell(p):
    n = np.cross(p, np.roll(p, -1, axis=0)).sum(axis=0)
    norm = np.linalg.norm(n)
    return n / max(norm, 1e-300), 0.5 * norm


def model_edges_closed(polygons: list) -> bool:
    """True when every edge of the polygons (list of (k, 3) arrays, m) is shared by exactly two of them
    (vertices matched on a 1e-6 m grid)."""
    if not polygons:
        return False
    allp = np.vstack(polygons)
    _, inv = np.unique(np.round(allp / 1e-6).astype(np.int64), axis=0, return_inverse=True)
    inv = inv.ravel()
    counts = defaultdict(int)
    start = 0
    for p in polygons:
        ids = inv[start:start + len(p)]
        start += len(p)
        for a, b in zip(ids.tolist(), np.roll(ids, -1).tolist()):
            if a != b:
                counts[(min(a, b), max(a, b))] += 1
    return all(c == 2 for c in counts.values())


def model_mesh(polygons: list) -> tuple[np.ndarray, np.ndarray]:
    """Triangulate planar polygons (list of (k, 3) arrays, m; convex or not) with earcut in each
    polygon's plane. Returns vertices (V, 3) and triangles (T, 3) int64, winding as the polygons'."""
    verts, tris, base = [], [], 0
    for p in polygons:
        n, _ = _newell(p)
        e1 = p[1] - p[0]
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(n, e1)
        uv = np.stack([(p - p[0]) @ e1, (p - p[0]) @ e2], axis=1)
        t = np.asarray(triangulate_float64(uv, np.array([len(p)], dtype=np.uint32)), dtype=np.int64).reshape(-1, 3)
        tris.append(t + base)
        verts.append(p)
        base += len(p)
    if not verts:
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    return np.vstack(verts), np.vstack(tris)
