"""§3.6 route connection: ant colony optimisation on the collapsed energy graph, and an LKH reference.

The paper connects the viewpoints with ACO (up to 500 iterations, stopping when the best energy is
unchanged for several iterations). Here it is a MAX-MIN ant system (Stuetzle & Hoos 2000): pheromone
bounds tau_min..tau_max, candidate lists (nearest nodes by cost), every ant's tour improved by 2-opt and
Or-opt local search with neighbour lists and don't-look bits (an ant's search starts only from the
ends of edges that differ from the best tour), all compiled with numba. The colony's best tour is
finally polished by iterated local search: segment-local double-bridge kicks (20 per node), each
followed by the same local search, kept when shorter. On 1,000 point views this takes the transit
energy from ~1 % to ~0.3 % above LKH for under a second.

Strips: each flight strip is a pair of nodes joined by a forced edge (`EnergyGraph.node_partner`). An ant
that enters a strip end flies to the other end next; a 2-opt move never removes a forced edge (reversing
a segment keeps every strip inside it whole and flips its direction); an Or-opt move never cuts one.

Costs: the solvers minimise the symmetric part (c + c.T) / 2 of the transit costs, which is exact for
closed tours (see `EnergyGraph`); the returned energy is summed with the directed costs.

Big sites: on a sparse energy graph (above `[route] dense_graph_max_nodes`) the candidate lists are each
node's cheapest stored legs, the pheromone lives on them only (`_mmas_sparse`), and any other leg a move
or the tour's closing needs is costed on demand (`EnergyGraph.leg_costs`), so memory is O(n k).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numba
import numpy as np
from numba.extending import overload

from semplan_ops.core.errors import InfeasiblePlanError
from semplan_ops.route.energy import EnergyGraph, _demand_leg, _lookup
from semplan_ops.core.params import RouteParams

#: Probability that the MMAS converged colony rebuilds the best tour (Stuetzle & Hoos' p_best).
_P_BEST = 0.05
#: Final iterated local search: double-bridge kicks per node, longest run moved by a kick (nodes).
_KICKS_PER_NODE = 20
_KICK_MAX_SEG = 30
#: Largest sparse graph LKH expands to its full matrix (elkai holds it as Python lists), nodes.
_LKH_MAX_SPARSE_NODES = 6000
#: Minimum energy improvement counted as a move or a new best, J.
_EPS = 1e-7


@dataclass(frozen=True)
class Route:
    """A closed tour over the energy graph's nodes.

    node_order (n,) int64: a permutation of the graph nodes starting at node 0 (home); the tour returns
    to home after the last node; both nodes of each strip are adjacent. energy_j: total energy of the
    tour (directed transit costs + strip internal legs + photo stops), J, as one sortie. solver: "aco" or
    "lkh"; iterations: ACO iterations run (LKH runs); seconds: solver wall time.
    """

    node_order: np.ndarray
    energy_j: float
    solver: str
    iterations: int
    seconds: float


def tour_energy(graph: EnergyGraph, node_order) -> float:
    """Energy (J) of the closed tour node_order (n,) as one sortie: directed transit legs, strip internal
    legs in the direction flown, and every photo stop (photos taken on the move cost no stop)."""
    t = np.asarray(node_order, dtype=np.int64)
    a, b = t, np.roll(t, -1)
    forced = graph.node_partner[a] == b
    e = graph.leg_costs(a[~forced], b[~forced]).sum()
    sidx = np.searchsorted(graph.strip_ids, graph.node_strip[a[forced]])
    forward = graph.strip_nodes[sidx, 0] == a[forced]
    e += np.where(forward, graph.strip_cost[sidx, 0], graph.strip_cost[sidx, 1]).sum()
    return float(e + graph.n_stops * graph.photo_energy_j)


def check_tour(graph: EnergyGraph, node_order) -> None:
    """Raise RuntimeError unless node_order is a permutation starting at home with every strip whole."""
    t = np.asarray(node_order, dtype=np.int64)
    n = graph.n_nodes
    if len(t) != n or t[0] != 0 or not np.array_equal(np.sort(t), np.arange(n)):
        raise RuntimeError("tour is not a permutation of the graph nodes starting at home")
    pos = np.empty(n, dtype=np.int64)
    pos[t] = np.arange(n)
    ends = graph.strip_nodes
    gap = np.abs(pos[ends[:, 0]] - pos[ends[:, 1]])
    if np.any((gap != 1) & (gap != n - 1)):
        raise RuntimeError("tour splits a flight strip")


def _solver_matrix(graph: EnergyGraph, cluster_switch_j: float = 0.0) -> np.ndarray:
    """Symmetric transit costs with the forced strip edges at 0 (their cost is a constant of the tour),
    plus cluster_switch_j (J) on every leg between two classes (`_switches` on `EnergyGraph.node_cluster`:
    the buildings' views, each terrain class), so the tour finishes a class's views before it leaves them
    and switches altitude band rarely; legs from and to home are not charged."""
    d = graph.symmetric_cost()
    if cluster_switch_j > 0:
        c = graph.node_cluster
        d = d + cluster_switch_j * _switches(c[:, None], c[None, :])
    a = graph.strip_nodes
    d[a[:, 0], a[:, 1]] = 0.0
    d[a[:, 1], a[:, 0]] = 0.0
    if not np.all(np.isfinite(d)):
        raise RuntimeError("energy graph has infinite legs: some viewpoint has no safe connection")
    return d


@numba.vectorize(["boolean(int64, int64)"], cache=True)
def _switches(ci, cj):
    """The one cluster-switch rule: a leg between flight-order groups ci != cj of different classes,
    neither of them home (-1), is charged cluster_switch_j by the solvers. Two buildings (ci, cj >= 0)
    are one class: a leg between them is not charged, so a street's two facing facades are flown along
    the street instead of each building in its own loop over the roofs (bench_energy, street site:
    path 16.9 -> 14.4 km, transit 12.2 -> 9.2 %)."""
    return ci != cj and ci != -1 and cj != -1 and (ci < 0 or cj < 0)


def _sparse_solver(graph: EnergyGraph, cluster_switch_j: float = 0.0) -> tuple:
    """The solvers' costs of a sparse graph as the tuple the numba kernels read (`_d`): per stored leg k
    the symmetric cost (c_ij + c_ji) / 2 plus the cluster switch, 0 on forced strip edges; any other leg
    on demand (`_demand_cost`, memoised in a hash table). Same rules as `_solver_matrix`."""
    n = graph.n_nodes
    ptr, to = graph.leg_ptr, graph.leg_to
    src = np.repeat(np.arange(n, dtype=np.int64), np.diff(ptr))
    rev = np.searchsorted(src * n + to, to * n + src)
    sval = 0.5 * (graph.leg_cost + graph.leg_cost[rev])
    if cluster_switch_j > 0:
        sval = sval + cluster_switch_j * _switches(graph.node_cluster[src], graph.node_cluster[to])
    sval[graph.node_partner[src] == to] = 0.0
    if not np.all(np.isfinite(sval)):
        raise RuntimeError("energy graph has infinite legs: some viewpoint has no safe connection")
    size = 1 << int(np.clip(np.ceil(np.log2(64 * n)), 16, 22))
    return (ptr, to, sval, graph.node_partner.astype(np.int64), graph.node_xyz, graph.node_cluster.astype(np.int64),
            float(cluster_switch_j), *graph.demand_args(), np.full(size, -1, dtype=np.int64), np.zeros(size))


def _sparse_candidates(sp: tuple, k: int) -> np.ndarray:
    """(n, k') nearest stored legs of each node by solver cost, nearest first (k' = min(k, fewest stored
    legs of a node))."""
    ptr, to, sval = sp[0], sp[1], sp[2]
    degree = np.diff(ptr)
    k = int(min(k, degree.min()))
    src = np.repeat(np.arange(len(degree)), degree)
    order = np.lexsort((sval, src))
    return np.ascontiguousarray(to[order][ptr[:-1, None] + np.arange(k)]).astype(np.int64)


#: Rows of the cost matrix `_candidates` ranks at a time (bounds its (rows, n) temporaries).
_CANDIDATE_ROWS = 256


def _candidates(d: np.ndarray, k: int) -> np.ndarray:
    """(n, k') nearest nodes of each node by cost, nearest first, self excluded (k' = min(k, n - 1)).

    Ranked a block of rows at a time (each row on its own, so the same candidates as all rows at once):
    no (n, n) temporaries besides d (issue 18)."""
    n = len(d)
    k = min(k, n - 1)
    out = np.empty((n, k), dtype=np.int64)
    for lo in range(0, n, _CANDIDATE_ROWS):
        hi = min(lo + _CANDIDATE_ROWS, n)
        # self excluded by an infinite diagonal (the same order as adding one: d is finite)
        dd = d[lo:hi].copy()
        dd[np.arange(hi - lo), np.arange(lo, hi)] = np.inf
        idx = np.argpartition(dd, k - 1, axis=1)[:, :k] if k < n - 1 else np.argsort(dd, axis=1)[:, :k]
        order = np.argsort(np.take_along_axis(dd, idx, axis=1), axis=1, kind="stable")
        out[lo:hi] = np.take_along_axis(idx, order, axis=1)
    return out


# ---------------------------------------------------------------------------------------------------
# numba kernels. The local search and the final polish read costs through `_d`, so they work on a dense
# (n, n) matrix (exactly as before) or on a sparse graph's tuple (`_sparse_solver`).

#: Slots probed in the on-demand cost table of a sparse graph before the last one is overwritten.
_HASH_PROBES = 32


@numba.njit(cache=True)
def _demand_cost(sp, i, j):
    """Solver cost of the on-demand leg i - j of a sparse graph (symmetric part + cluster switch),
    memoised in the tuple's open-addressing table (a full probe run overwrites its last slot)."""
    partner, xyz, cluster = sp[3], sp[4], sp[5]
    keys, vals = sp[15], sp[16]
    n = partner.shape[0]
    key = min(i, j) * n + max(i, j)
    mask = keys.shape[0] - 1
    h = ((key ^ (key >> 17)) * 0x9E3779B1) & mask
    slot = h
    for r in range(_HASH_PROBES):
        slot = (h + r) & mask
        if keys[slot] == key:
            return vals[slot]
        if keys[slot] == -1:
            break
    e_ij, e_ji, _ = _demand_leg(xyz[i, 0], xyz[i, 1], xyz[i, 2], xyz[j, 0], xyz[j, 1], xyz[j, 2],
                                sp[7], sp[8], sp[9], sp[10], sp[11], sp[12], sp[13], sp[14])
    v = 0.5 * (e_ij + e_ji)
    if _switches(cluster[i], cluster[j]):
        v += sp[6]
    keys[slot] = key
    vals[slot] = v
    return v


@numba.njit(cache=True)
def _sparse_cost(sp, i, j):
    """Solver cost i - j of a sparse graph: 0 on the diagonal and forced strip edges, the stored leg's,
    else on demand."""
    if i == j or sp[3][i] == j:
        return 0.0
    k = _lookup(sp[0], sp[1], i, j)
    if k >= 0:
        return sp[2][k]
    return _demand_cost(sp, i, j)


def _d(dd, i, j):
    """Solver cost i - j: dd[i, j] of a dense matrix, `_sparse_cost` of a sparse graph's tuple."""
    return dd[i, j] if isinstance(dd, np.ndarray) else _sparse_cost(dd, i, j)


def _is_dense(dd):
    """True for a dense cost matrix (the kernels then recompute tour lengths exactly as before)."""
    return isinstance(dd, np.ndarray)


@overload(_d, jit_options={"cache": True})
def _d_overload(dd, i, j):
    if isinstance(dd, numba.types.Array):
        return lambda dd, i, j: dd[i, j]
    return lambda dd, i, j: _sparse_cost(dd, i, j)


@overload(_is_dense, jit_options={"cache": True})
def _is_dense_overload(dd):
    dense = isinstance(dd, numba.types.Array)
    return lambda dd: dense


@numba.njit(cache=True)
def _tour_length(d, t):
    s = 0.0
    n = t.shape[0]
    for i in range(n):
        s += _d(d, t[i], t[(i + 1) % n])
    return s


@numba.njit(cache=True)
def _reverse(t, pos, i, j):
    """Reverse the cyclic tour segment from position i forward to position j (or, equivalently for a
    symmetric tour, its complement, whichever is shorter)."""
    n = t.shape[0]
    length = (j - i) % n + 1
    if 2 * length > n:
        i, j = (j + 1) % n, (i - 1) % n
        length = n - length
    for _ in range(length // 2):
        a, b = t[i], t[j]
        t[i], t[j] = b, a
        pos[b], pos[a] = i, j
        i = (i + 1) % n
        j = (j - 1) % n


@numba.njit(cache=True)
def _or_move(t, pos, i, seg_len, c, after, reverse):
    """Move the segment of seg_len nodes starting at position i next to node c (after c if `after`,
    else before it), reversed if `reverse`; rebuilds the tour array (O(n))."""
    n = t.shape[0]
    seg = np.empty(seg_len, dtype=np.int64)
    for k in range(seg_len):
        seg[k] = t[(i + k) % n]
    if reverse:
        seg = seg[::-1].copy()
    rest = np.empty(n - seg_len, dtype=np.int64)
    for k in range(n - seg_len):
        rest[k] = t[(i + seg_len + k) % n]
    out = 0
    for k in range(n - seg_len):
        node = rest[k]
        if node == c and not after:
            for s in range(seg_len):
                t[out] = seg[s]
                out += 1
        t[out] = node
        out += 1
        if node == c and after:
            for s in range(seg_len):
                t[out] = seg[s]
                out += 1
    for k in range(n):
        pos[t[k]] = k


@numba.njit(cache=True)
def _local_search(d, t, cand, partner, active):
    """2-opt + Or-opt (segments of 1-3 nodes, both orientations) in place, until no move improves
    around an active node. Never removes a forced edge (partner[a] == b). Don't-look bits drive the
    search: `active` (n,) bool marks the nodes to start from (all of them for a full local optimum;
    an ant's tour only activates the ends of edges not in the best tour). Modifies `active`. Returns
    the total gain (the tour got this much shorter). d: cost matrix or sparse tuple (`_d`)."""
    n = t.shape[0]
    pos = np.empty(n, dtype=np.int64)
    for k in range(n):
        pos[t[k]] = k
    # A node is on the stack only while active, so n slots suffice.
    stack = np.empty(n + 8, dtype=np.int64)
    top = 0
    for k in range(n):
        if active[t[n - 1 - k]]:
            stack[top] = t[n - 1 - k]
            top += 1
    ncand = cand.shape[1]
    total = 0.0
    while top > 0:
        top -= 1
        a = stack[top]
        active[a] = False
        improved = False
        # 2-opt, both tour neighbours of a.
        for direction in range(2):
            if improved:
                break
            ia = pos[a]
            b = t[(ia + 1) % n] if direction == 0 else t[(ia - 1) % n]
            if partner[a] == b:
                continue
            dab = _d(d, a, b)
            for k in range(ncand):
                c = cand[a, k]
                g1 = dab - _d(d, a, c)
                if g1 <= _EPS:
                    break
                ic = pos[c]
                e = t[(ic + 1) % n] if direction == 0 else t[(ic - 1) % n]
                if c == b or e == a or partner[c] == e:
                    continue
                gain = g1 + _d(d, c, e) - _d(d, b, e)
                if gain > _EPS:
                    total += gain
                    if direction == 0:
                        _reverse(t, pos, (ia + 1) % n, ic)
                    else:
                        _reverse(t, pos, ic, (ia - 1) % n)
                    for x in (a, b, c, e):
                        if not active[x]:
                            active[x] = True
                            stack[top] = x
                            top += 1
                    improved = True
                    break
        if improved:
            if not active[a]:
                active[a] = True
                stack[top] = a
                top += 1
            continue
        # Or-opt: segments of 1-3 nodes that start or end at a.
        for seg_len in range(1, 4):
            if improved or seg_len > n - 3:
                break
            for side in range(2):
                if improved:
                    break
                i = pos[a] if side == 0 else (pos[a] - seg_len + 1) % n
                s1 = t[i]
                s2 = t[(i + seg_len - 1) % n]
                p = t[(i - 1) % n]
                q = t[(i + seg_len) % n]
                if partner[p] == s1 or partner[s2] == q:
                    continue
                g_rem = _d(d, p, s1) + _d(d, s2, q) - _d(d, p, q)
                if g_rem <= _EPS:
                    continue
                for end in range(2):
                    if improved:
                        break
                    x = s1 if end == 0 else s2
                    for k in range(ncand):
                        c = cand[x, k]
                        if _d(d, x, c) >= g_rem:
                            break
                        off = (pos[c] - i) % n
                        if off < seg_len:
                            continue
                        for after in range(2):
                            y = t[(pos[c] + 1) % n] if after == 1 else t[(pos[c] - 1) % n]
                            if partner[c] == y:
                                continue
                            offy = (pos[y] - i) % n
                            if offy < seg_len:
                                continue
                            # x sits next to c, the other segment end next to y.
                            other = s2 if x == s1 else s1
                            added = _d(d, c, x) + _d(d, other, y) - _d(d, c, y)
                            if g_rem - added > _EPS:
                                total += g_rem - added
                                # after: c, x..other, y ; before: y, other..x, c
                                rev = (x == s2) if after == 1 else (x == s1)
                                _or_move(t, pos, i, seg_len, c, after == 1, rev)
                                for z in (p, q, s1, s2, c, y):
                                    if not active[z]:
                                        active[z] = True
                                        stack[top] = z
                                        top += 1
                                improved = True
                                break
                        if improved:
                            break
    return total


@numba.njit(cache=True)
def _construct(total, cand_total, cand, partner, start, t, greedy):
    """One ant's tour into t (n,). A strip end leads to its partner; otherwise a random-proportional
    choice among the unvisited candidates by weight total[i, j] = tau^alpha eta^beta (cand_total[i, k]
    = total[i, cand[i, k]], contiguous), or the best unvisited node of all when no candidate is left.
    greedy: always the best (nearest neighbour)."""
    n = t.shape[0]
    # Unvisited nodes as a swap-remove list, so the fallback scan only sees unvisited ones.
    left = np.arange(n)
    where = np.arange(n)
    ncand = cand.shape[1]
    w = np.empty(ncand)
    nxt = start
    for step in range(n):
        if step > 0:
            cur = t[step - 1]
            nxt = -1
            p = partner[cur]
            if p >= 0 and where[p] < n - step:
                nxt = p
            else:
                size = n - step
                acc = 0.0
                for k in range(ncand):
                    j = cand[cur, k]
                    w[k] = cand_total[cur, k] if where[j] < size else 0.0
                    acc += w[k]
                if acc > 0.0 and greedy:
                    for k in range(ncand):
                        if w[k] > 0.0:
                            nxt = cand[cur, k]
                            break
                elif acc > 0.0:
                    r = np.random.random() * acc
                    run = 0.0
                    for k in range(ncand):
                        run += w[k]
                        if w[k] > 0.0 and run >= r:
                            nxt = cand[cur, k]
                            break
                    if nxt < 0:
                        for k in range(ncand - 1, -1, -1):
                            if w[k] > 0.0:
                                nxt = cand[cur, k]
                                break
                else:
                    best = -1.0
                    for k in range(size):
                        j = left[k]
                        if total[cur, j] > best:
                            best = total[cur, j]
                            nxt = j
        t[step] = nxt
        # Remove nxt: swap it with the last unvisited entry.
        last = n - step - 1
        k = where[nxt]
        other = left[last]
        left[k], left[last] = other, nxt
        where[other], where[nxt] = k, last


@numba.njit(cache=True)
def _neighbours(t, succ, pred):
    """succ[x], pred[x]: tour neighbours of every node of the cyclic tour t."""
    n = t.shape[0]
    for k in range(n):
        succ[t[k]] = t[(k + 1) % n]
        pred[t[k]] = t[(k - 1) % n]


@numba.njit(cache=True)
def _changed_ends(t, succ, pred, active):
    """active[x] = x is an end of an edge of t that is not in the tour with neighbours succ/pred."""
    n = t.shape[0]
    active[:] = False
    for k in range(n):
        a = t[k]
        b = t[(k + 1) % n]
        if not (succ[a] == b or pred[a] == b):
            active[a] = True
            active[b] = True


@numba.njit(cache=True)
def _kick_polish(d, t, cand, partner, kicks, max_seg):
    """Iterated local search on the tour t (in place): `kicks` segment-local double-bridge kicks (swap
    two adjacent runs of 1..max_seg nodes, never cutting a forced edge), each followed by the local
    search from the six cut ends, kept when the tour gets shorter. Uses numba's seeded RNG. d: cost
    matrix or sparse tuple (`_d`)."""
    n = t.shape[0]
    if n < 8:
        return
    dense = _is_dense(d)
    best_len = _tour_length(d, t)
    trial = np.empty(n, dtype=np.int64)
    active = np.zeros(n, dtype=np.bool_)
    seg = min(max_seg, (n - 2) // 3)
    for _ in range(kicks):
        i = np.random.randint(n)
        l1 = 1 + np.random.randint(seg)
        l2 = 1 + np.random.randint(seg)
        # Cut after positions i, i + l1, i + l1 + l2: runs B = (i, i + l1], C = (i + l1, i + l1 + l2].
        a = t[i % n]
        b1 = t[(i + 1) % n]
        b2 = t[(i + l1) % n]
        c1 = t[(i + l1 + 1) % n]
        c2 = t[(i + l1 + l2) % n]
        e = t[(i + l1 + l2 + 1) % n]
        if partner[a] == b1 or partner[b2] == c1 or partner[c2] == e:
            continue
        for k in range(n):
            trial[k] = t[(i + 1 + k) % n]
        # trial = B C rest (a is last); write C B rest.
        for k in range(l2):
            trial[k] = t[(i + l1 + 1 + k) % n]
        for k in range(l1):
            trial[l2 + k] = t[(i + 1 + k) % n]
        active[:] = False
        for x in (a, b1, b2, c1, c2, e):
            active[x] = True
        gain = _local_search(d, trial, cand, partner, active)
        if dense:
            length = _tour_length(d, trial)
        else:
            # A sparse graph's tour length is updated from the kick's three edges and the search's gain.
            length = (best_len + _d(d, a, c1) + _d(d, c2, b1) + _d(d, b2, e) - _d(d, a, b1) - _d(d, b2, c1)
                      - _d(d, c2, e) - gain)
        if length < best_len - _EPS:
            best_len = length
            t[:] = trial


@numba.njit(cache=True)
def _mmas_limits(best_len, rho, root, avg):
    """MMAS pheromone bounds (tau_max, tau_min) for the best tour length so far (Stuetzle & Hoos: tau_min
    from the probability _P_BEST of constructing the best tour again; root = _P_BEST^(1/n), avg = n/2)."""
    tau_max = 1.0 / (rho * max(best_len, 1e-12))
    return tau_max, tau_max * (1.0 - root) / ((avg - 1.0) * root)


@numba.njit(cache=True)
def _deposit_tour(it, best, best_len, it_best, it_len):
    """(tour, length) that deposits in iteration `it`: iteration-best early, global-best ever more often
    (Stuetzle & Hoos' schedule)."""
    every = 5 if it < 25 else (3 if it < 75 else (2 if it < 125 else 1))
    if it % every == 0:
        return best, best_len
    return it_best, it_len


@numba.njit(cache=True)
def _mmas(d, eta_beta, cand, partner, n_ants, max_iter, stall, alpha, rho, seed):
    """MAX-MIN ant system with local search, then `_kick_polish` of the best tour (_KICKS_PER_NODE x n
    kicks). Returns (best tour, iterations run)."""
    np.random.seed(seed)
    n = d.shape[0]
    # Start: nearest-neighbour tour (respecting strips) + local search.
    best = np.empty(n, dtype=np.int64)
    ncand = cand.shape[1]
    cand_total = np.empty((n, ncand))
    for i in range(n):
        for k in range(ncand):
            cand_total[i, k] = eta_beta[i, cand[i, k]]
    _construct(eta_beta, cand_total, cand, partner, 0, best, True)
    active = np.ones(n, dtype=np.bool_)
    _local_search(d, best, cand, partner, active)
    succ = np.empty(n, dtype=np.int64)
    pred = np.empty(n, dtype=np.int64)
    _neighbours(best, succ, pred)
    best_len = _tour_length(d, best)
    avg = max(n / 2.0, 2.0)
    root = _P_BEST ** (1.0 / n)
    tau_max, tau_min = _mmas_limits(best_len, rho, root, avg)
    tau = np.full((n, n), tau_max)
    total = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            total[i, j] = (tau_max if alpha == 1.0 else tau_max ** alpha) * eta_beta[i, j]
        for k in range(ncand):
            cand_total[i, k] = total[i, cand[i, k]]
    t = np.empty(n, dtype=np.int64)
    it_best = np.empty(n, dtype=np.int64)
    unchanged = 0
    it = 0
    while it < max_iter and unchanged < stall:
        it += 1
        it_len = np.inf
        for _ in range(n_ants):
            _construct(total, cand_total, cand, partner, 0, t, False)
            _changed_ends(t, succ, pred, active)
            _local_search(d, t, cand, partner, active)
            length = _tour_length(d, t)
            if length < it_len:
                it_len = length
                it_best[:] = t
        if it_len < best_len - _EPS:
            best_len = it_len
            best[:] = it_best
            _neighbours(best, succ, pred)
            unchanged = 0
            tau_max, tau_min = _mmas_limits(best_len, rho, root, avg)
        else:
            unchanged += 1
        dep, dep_len = _deposit_tour(it, best, best_len, it_best, it_len)
        # One pass over the matrix (memory-bound): evaporate, clamp to [tau_min, tau_max], and the choice
        # weights of the next iteration; then the deposit on the n tour edges.
        for i in range(n):
            for j in range(n):
                v = min(max(tau[i, j] * (1.0 - rho), tau_min), tau_max)
                tau[i, j] = v
                total[i, j] = (v if alpha == 1.0 else v ** alpha) * eta_beta[i, j]
        amount = 1.0 / max(dep_len, 1e-12)
        for k in range(n):
            a = dep[k]
            b = dep[(k + 1) % n]
            v = min(tau[a, b] + amount, tau_max)
            tau[a, b] = v
            tau[b, a] = v
            w = v if alpha == 1.0 else v ** alpha
            total[a, b] = w * eta_beta[a, b]
            total[b, a] = w * eta_beta[b, a]
        for i in range(n):
            for k in range(ncand):
                cand_total[i, k] = total[i, cand[i, k]]
    _kick_polish(d, best, cand, partner, _KICKS_PER_NODE * n, _KICK_MAX_SEG)
    return best, it


@numba.njit(cache=True)
def _cand_costs(sp, cand):
    """(n, k) solver costs of the candidate edges of a sparse graph."""
    out = np.empty(cand.shape)
    for i in range(cand.shape[0]):
        for k in range(cand.shape[1]):
            out[i, k] = _sparse_cost(sp, i, cand[i, k])
    return out


@numba.njit(cache=True)
def _construct_sparse(sp, cand_total, cand, partner, start, t, greedy):
    """`_construct` on a sparse graph's tuple `sp`: the same choice among the candidates by weight
    cand_total (n, k); with no unvisited candidate left, the unvisited node of the cheapest stored leg,
    else the unvisited node of the cheapest straight leg (length x energy per metre + climb_n |dz| / 2
    + cluster switch: a lower bound of its cost)."""
    n = t.shape[0]
    ptr, to, sval, xyz, cluster = sp[0], sp[1], sp[2], sp[4], sp[5]
    per_m, climb_n = sp[13], sp[14]
    left = np.arange(n)
    where = np.arange(n)
    ncand = cand.shape[1]
    w = np.empty(ncand)
    nxt = start
    for step in range(n):
        if step > 0:
            cur = t[step - 1]
            nxt = -1
            p = partner[cur]
            size = n - step
            if p >= 0 and where[p] < size:
                nxt = p
            else:
                acc = 0.0
                for k in range(ncand):
                    j = cand[cur, k]
                    w[k] = cand_total[cur, k] if where[j] < size else 0.0
                    acc += w[k]
                if acc > 0.0 and greedy:
                    for k in range(ncand):
                        if w[k] > 0.0:
                            nxt = cand[cur, k]
                            break
                elif acc > 0.0:
                    r = np.random.random() * acc
                    run = 0.0
                    for k in range(ncand):
                        run += w[k]
                        if w[k] > 0.0 and run >= r:
                            nxt = cand[cur, k]
                            break
                    if nxt < 0:
                        for k in range(ncand - 1, -1, -1):
                            if w[k] > 0.0:
                                nxt = cand[cur, k]
                                break
                else:
                    best = np.inf
                    for k in range(ptr[cur], ptr[cur + 1]):
                        j = to[k]
                        if where[j] < size and sval[k] < best:
                            best = sval[k]
                            nxt = j
                    if nxt < 0:
                        for k in range(size):
                            j = left[k]
                            dx = xyz[j, 0] - xyz[cur, 0]
                            dy = xyz[j, 1] - xyz[cur, 1]
                            dz = xyz[j, 2] - xyz[cur, 2]
                            e = math.sqrt(dx * dx + dy * dy + dz * dz) * per_m + 0.5 * climb_n * abs(dz)
                            if _switches(cluster[cur], cluster[j]):
                                e += sp[6]
                            if e < best:
                                best = e
                                nxt = j
        t[step] = nxt
        last = n - step - 1
        k = where[nxt]
        other = left[last]
        left[k], left[last] = other, nxt
        where[other], where[nxt] = k, last


@numba.njit(cache=True)
def _deposit(tau, cand_total, eta, cand, a, b, amount, tau_max, alpha):
    """Pheromone deposit on the candidate edge a -> b of a sparse colony (none when b is not a candidate
    of a), clamped to tau_max, and its choice weight."""
    for k in range(cand.shape[1]):
        if cand[a, k] == b:
            v = min(tau[a, k] + amount, tau_max)
            tau[a, k] = v
            cand_total[a, k] = (v if alpha == 1.0 else v ** alpha) * eta[a, k]
            return


@numba.njit(cache=True)
def _mmas_sparse(sp, eta, cand, partner, n_ants, max_iter, stall, alpha, rho, seed):
    """`_mmas` on a sparse graph: pheromone and choice weights on the candidate edges only (n, k);
    eta (n, k) = eta^beta of each candidate edge. Returns (best tour, iterations run)."""
    np.random.seed(seed)
    n = partner.shape[0]
    ncand = cand.shape[1]
    best = np.empty(n, dtype=np.int64)
    cand_total = eta.copy()
    _construct_sparse(sp, cand_total, cand, partner, 0, best, True)
    active = np.ones(n, dtype=np.bool_)
    _local_search(sp, best, cand, partner, active)
    succ = np.empty(n, dtype=np.int64)
    pred = np.empty(n, dtype=np.int64)
    _neighbours(best, succ, pred)
    best_len = _tour_length(sp, best)
    avg = max(n / 2.0, 2.0)
    root = _P_BEST ** (1.0 / n)
    tau_max, tau_min = _mmas_limits(best_len, rho, root, avg)
    tau = np.full((n, ncand), tau_max)
    for i in range(n):
        for k in range(ncand):
            cand_total[i, k] = (tau_max if alpha == 1.0 else tau_max ** alpha) * eta[i, k]
    t = np.empty(n, dtype=np.int64)
    it_best = np.empty(n, dtype=np.int64)
    unchanged = 0
    it = 0
    while it < max_iter and unchanged < stall:
        it += 1
        it_len = np.inf
        for _ in range(n_ants):
            _construct_sparse(sp, cand_total, cand, partner, 0, t, False)
            _changed_ends(t, succ, pred, active)
            _local_search(sp, t, cand, partner, active)
            length = _tour_length(sp, t)
            if length < it_len:
                it_len = length
                it_best[:] = t
        if it_len < best_len - _EPS:
            best_len = it_len
            best[:] = it_best
            _neighbours(best, succ, pred)
            unchanged = 0
            tau_max, tau_min = _mmas_limits(best_len, rho, root, avg)
        else:
            unchanged += 1
        dep, dep_len = _deposit_tour(it, best, best_len, it_best, it_len)
        for i in range(n):
            for k in range(ncand):
                v = min(max(tau[i, k] * (1.0 - rho), tau_min), tau_max)
                tau[i, k] = v
                cand_total[i, k] = (v if alpha == 1.0 else v ** alpha) * eta[i, k]
        amount = 1.0 / max(dep_len, 1e-12)
        for k in range(n):
            a = dep[k]
            b = dep[(k + 1) % n]
            _deposit(tau, cand_total, eta, cand, a, b, amount, tau_max, alpha)
            _deposit(tau, cand_total, eta, cand, b, a, amount, tau_max, alpha)
    _kick_polish(sp, best, cand, partner, _KICKS_PER_NODE * n, _KICK_MAX_SEG)
    return best, it


def _rotate_home(t: np.ndarray) -> np.ndarray:
    """The cyclic tour rotated to start at node 0."""
    k = int(np.flatnonzero(t == 0)[0])
    return np.roll(t, -k).astype(np.int64)


def solve_aco(graph: EnergyGraph, params: RouteParams = RouteParams()) -> Route:
    """MAX-MIN ant colony optimisation of the closed tour from home (§3.6).

    Uses params.aco_iterations, aco_stall_iterations, aco_ants, aco_alpha, aco_beta, aco_evaporation,
    candidate_list_size and seed; the same seed gives the same route. On a sparse graph the candidates
    are each node's cheapest stored legs and the colony's pheromone lives on them (`_mmas_sparse`).
    """
    t0 = time.perf_counter()
    n = graph.n_nodes
    if n <= 3:
        order = np.arange(n, dtype=np.int64)
        return Route(order, tour_energy(graph, order), "aco", 0, time.perf_counter() - t0)
    partner = graph.node_partner.astype(np.int64)
    if graph.is_sparse:
        sp = _sparse_solver(graph, params.cluster_switch_j)
        cand = _sparse_candidates(sp, params.candidate_list_size)
        sval = sp[2]
        scale = float(sval[sval > 0].mean()) if np.any(sval > 0) else 1.0
        c = _cand_costs(sp, cand)
        eta = np.ascontiguousarray((1.0 / (c / scale + 1e-6)) ** params.aco_beta)
        tour, iters = _mmas_sparse(sp, eta, cand, partner, params.aco_ants, params.aco_iterations,
                                   params.aco_stall_iterations, params.aco_alpha, params.aco_evaporation, params.seed)
    else:
        d = _solver_matrix(graph, params.cluster_switch_j)
        scale = float(d[d > 0].mean()) if np.any(d > 0) else 1.0
        # (1 / (d / scale + 1e-6)) ** beta, in one (n, n) buffer (the same operations, in place)
        eta_beta = d / scale
        eta_beta += 1e-6
        np.divide(1.0, eta_beta, out=eta_beta)
        eta_beta **= params.aco_beta
        cand = _candidates(d, params.candidate_list_size)
        tour, iters = _mmas(d, eta_beta, cand, partner, params.aco_ants, params.aco_iterations,
                            params.aco_stall_iterations, params.aco_alpha, params.aco_evaporation, params.seed)
    order = _rotate_home(tour)
    check_tour(graph, order)
    return Route(order, tour_energy(graph, order), "aco", int(iters), time.perf_counter() - t0)


def solve_lkh(graph: EnergyGraph, runs: int = 1, seed: int = 0, cluster_switch_j: float = 0.0) -> Route:
    """Reference tour by LKH (elkai) on the same collapsed graph.

    elkai takes a symmetric integer matrix and cannot take LKH's fixed edges, so strips are forced by
    a cost transform: costs are scaled to integers <= 100,000 and M = max + 1 is added to every
    non-strip edge (strip edges cost 0), which makes dropping a strip edge always worse in LKH's moves.
    The tour is verified to keep every strip whole. `seed` is accepted for API symmetry (elkai fixes
    LKH's own seed). cluster_switch_j: the same group-switch charge as the ACO's (`_solver_matrix`).
    A sparse graph is expanded to all its legs (stored and on demand, `EnergyGraph.dense_cost`), up to
    _LKH_MAX_SPARSE_NODES nodes.
    """
    import elkai

    t0 = time.perf_counter()
    n = graph.n_nodes
    if graph.is_sparse and n > _LKH_MAX_SPARSE_NODES:
        raise InfeasiblePlanError(f"[route] solver = \"lkh\" takes every leg of the energy graph as one matrix: its {n} "
                                  f"nodes are more than {_LKH_MAX_SPARSE_NODES}; use solver = \"aco\"")
    if n <= 3:
        order = np.arange(n, dtype=np.int64)
        return Route(order, tour_energy(graph, order), "lkh", 0, time.perf_counter() - t0)
    d = _solver_matrix(graph, cluster_switch_j)
    scale = 100_000.0 / max(float(d.max()), 1e-12)
    w = np.rint(d * scale).astype(np.int64)
    big = int(w.max()) + 1
    forced = np.zeros((n, n), dtype=bool)
    forced[graph.strip_nodes[:, 0], graph.strip_nodes[:, 1]] = True
    forced |= forced.T
    w = np.where(forced, 0, w + big)
    np.fill_diagonal(w, 0)
    tour = np.asarray(elkai.DistanceMatrix(w.tolist()).solve_tsp(runs=runs)[:-1], dtype=np.int64)
    order = _rotate_home(tour)
    check_tour(graph, order)
    return Route(order, tour_energy(graph, order), "lkh", int(runs), time.perf_counter() - t0)


def solve_route(graph: EnergyGraph, params: RouteParams = RouteParams()) -> Route:
    """The tour of `[route] solver`: "aco" (default) or "lkh"."""
    if params.solver == "lkh":
        return solve_lkh(graph, cluster_switch_j=params.cluster_switch_j)
    return solve_aco(graph, params)
