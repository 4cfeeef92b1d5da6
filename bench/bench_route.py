"""Route benchmark (§3.6): energy graph build, ACO vs LKH energy and run time on the same graph.

Instances: a synthetic 300 m x 300 m DSM with box buildings; (1) facade strips (15 m off each wall,
one per height level), roof strips, ground strips at 50 m and scattered point views (~1,500 views);
(2) 1,000 random 3D views, half in strips of 5; (3) 1,000 random point views (no strips).
ACO is warmed up first (numba compile time reported separately), then run for several seeds.

    .venv/bin/python bench/bench_route.py [--seeds 3] [--lkh-runs 1] [--sparse]

With --sparse each instance is also solved on its sparse graph (the leg set of big sites, see
`build_energy_graph`) against the same LKH.
"""

from __future__ import annotations

import argparse
import resource
import statistics
import time

import numpy as np
import pandas as pd

from semplan_ops.route.aco import solve_aco, solve_lkh
from semplan_ops.route.energy import EnergyModel, build_energy_graph
from semplan_ops.core.params import RouteParams
from semplan_ops.route.sorties import plan_sorties, route_summary, route_table
from semplan_ops.safety.shell import DSMShell, ShellCollider

D_SAFE = 5.0


def synthetic_instance(seed: int = 0, scale: float = 1.0):
    """(views DataFrame, collider, home (3,)) of a synthetic site; scale multiplies the view density."""
    rng = np.random.default_rng(seed)
    size = 300
    elev = np.zeros((size, size))
    boxes = []
    for _ in range(8):
        w, d, h = rng.uniform(15, 40), rng.uniform(15, 40), rng.uniform(8, 35)
        x0, y0 = rng.uniform(40, size - 80, 2)
        if any(abs(x0 - bx) < 55 and abs(y0 - by) < 55 for bx, by, *_ in boxes):
            continue
        elev[int(x0):int(x0 + w), int(y0):int(y0 + d)] = h
        boxes.append((x0, y0, w, d, h))
    shell = DSMShell(elevation=elev, cell_size=1.0, origin_xy=np.zeros(2), base_z=-1.0)
    rows = []
    strip = 0
    spacing = 5.0 / scale
    for x0, y0, w, d, h in boxes:
        off = 15.0
        for z in np.arange(5.0, h + 0.1, 6.0):
            for (ax, ay, bx, by) in ((x0 - off, y0, x0 - off, y0 + d), (x0 + w + off, y0, x0 + w + off, y0 + d),
                                     (x0, y0 - off, x0 + w, y0 - off), (x0, y0 + d + off, x0 + w, y0 + d + off)):
                n = max(int(np.hypot(bx - ax, by - ay) / spacing) + 1, 2)
                t = np.linspace(0, 1, n)
                rows += [(ax + f * (bx - ax), ay + f * (by - ay), z, strip, k) for k, f in enumerate(t)]
                strip += 1
        for yy in np.arange(y0 + 3, y0 + d, 10.0):
            n = max(int(w / spacing) + 1, 2)
            rows += [(x0 + f * w, yy, h + 15.0, strip, k) for k, f in enumerate(np.linspace(0, 1, n))]
            strip += 1
    for yy in np.arange(10.0, size, 40.0 / scale):
        n = int((size - 20) / (3 * spacing)) + 1
        rows += [(10 + f * (size - 20), yy, 50.0, strip, k) for k, f in enumerate(np.linspace(0, 1, n))]
        strip += 1
    pts = np.c_[rng.uniform(0, size, (int(150 * scale), 2)), rng.uniform(20, 45, int(150 * scale))]
    rows += [(x, y, z, -1, 0) for x, y, z in pts]
    a = np.array(rows, dtype=np.float64)
    collider = ShellCollider(shell)
    keep = ~collider.segments_blocked(a[:, :3], a[:, :3], D_SAFE)
    a = a[keep]
    views = pd.DataFrame({"view_id": np.arange(len(a)), "x": a[:, 0], "y": a[:, 1], "z": a[:, 2],
                          "pitch_deg": -30.0, "yaw_deg": 0.0, "strip_id": a[:, 3].astype(np.int64),
                          "strip_order": a[:, 4].astype(np.int64)})
    return views, collider, np.array([2.0, 2.0, 0.0])


def random_instance(seed: int = 0, n_views: int = 1000, strip_fraction: float = 0.5):
    """Random 3D views over the same kind of site: strip_fraction of them in straight strips of 5
    (5 m spacing, random heading), the rest point views. Returns (views, collider, home)."""
    views, collider, home = synthetic_instance(seed, 1.0)
    rng = np.random.default_rng(seed + 1)
    n_strips = int(n_views * strip_fraction) // 5
    start = rng.uniform(20, 280, (n_strips, 2))
    heading = rng.uniform(0, 2 * np.pi, n_strips)
    k = np.arange(5)
    sx = start[:, :1] + 5.0 * k * np.cos(heading)[:, None]
    sy = start[:, 1:] + 5.0 * k * np.sin(heading)[:, None]
    sz = np.repeat(rng.uniform(20, 50, (n_strips, 1)), 5, axis=1)
    n_pts = n_views - 5 * n_strips
    xyz = np.vstack([np.c_[sx.ravel(), sy.ravel(), sz.ravel()],
                     np.c_[rng.uniform(0, 300, (n_pts, 2)), rng.uniform(15, 50, n_pts)]])
    strip_id = np.r_[np.repeat(np.arange(n_strips), 5), np.full(n_pts, -1)]
    order = np.r_[np.tile(k, n_strips), np.zeros(n_pts, dtype=np.int64)]
    keep = ~collider.segments_blocked(xyz, xyz, D_SAFE)
    # A strip with a dropped view stays a strip of the remaining views (its legs may need detours).
    v = pd.DataFrame({"view_id": np.arange(len(xyz)), "x": xyz[:, 0], "y": xyz[:, 1], "z": xyz[:, 2],
                      "pitch_deg": -45.0, "yaw_deg": 0.0, "strip_id": strip_id, "strip_order": order})[keep]
    return v.reset_index(drop=True), collider, home


def artifact_instance(views_parquet: str, shell_zarr: str):
    """(views, collider, home) from pipeline artifacts: a safe_viewpoints Parquet (dropped rows removed)
    and a dsm_shell Zarr group (elevation, origin_xy; attrs cell_size, base_z). Home: the lowest shell
    cell within 30 m of the grid centre."""
    import zarr

    views = pd.read_parquet(views_parquet)
    if "safety_status" in views:
        views = views[views["safety_status"] != "dropped"].reset_index(drop=True)
    z = zarr.open_group(shell_zarr, mode="r")
    shell = DSMShell(elevation=np.asarray(z["elevation"]), cell_size=float(z.attrs["cell_size"]),
                     origin_xy=np.asarray(z["origin_xy"]), base_z=float(z.attrs["base_z"]))
    centres = shell.cell_centers().reshape(-1, 2)
    elev = shell.elevation.ravel()
    mid = shell.origin_xy + np.array(shell.shape) * shell.cell_size / 2
    near = np.flatnonzero(np.linalg.norm(centres - mid, axis=1) < 30.0)
    k = near[np.argmin(elev[near])]
    return views, ShellCollider(shell), np.r_[centres[k], elev[k]]


def _peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def bench(name, views, collider, home, seeds, lkh_runs, sparse=False):
    """Print graph build time, LKH and ACO (several seeds) energies and times for one instance; with
    sparse, also ACO on the instance's sparse graph (`build_energy_graph(..., dense_max_nodes=3)`)."""
    model = EnergyModel.from_params(RouteParams())
    t, c = time.perf_counter(), time.process_time()
    graph = build_energy_graph(views, collider, D_SAFE, model, home)
    t_graph, c_graph = time.perf_counter() - t, time.process_time() - c
    print(f"\n== {name}: {len(views)} views, {graph.strip_ids.size} strips, {graph.n_nodes} graph nodes, "
          f"{graph.n_detours} detours ({int(graph.detour_around.sum())} around at the leg's altitude), "
          f"{int(graph.view_on_move.sum())} photos on the move; energy graph {t_graph:.2f} s wall, {c_graph:.2f} s CPU")
    # Tour-independent energy (photo stops, strip legs at their mean): the transit ratio shows the
    # solver difference undiluted.
    const = graph.n_stops * graph.photo_energy_j + graph.strip_cost.mean(axis=1).sum()
    t, c = time.perf_counter(), time.process_time()
    # the same objective as the ACO's: transit energy + the charge per switch between buildings / classes
    lkh = solve_lkh(graph, runs=lkh_runs, cluster_switch_j=RouteParams().cluster_switch_j)
    print(f"LKH (elkai, runs={lkh_runs}): {lkh.energy_j / 3600:.3f} Wh in {time.perf_counter() - t:.2f} s wall, "
          f"{time.process_time() - c:.2f} s CPU")
    ratios, transit, times, cpus = [], [], [], []
    for seed in range(seeds):
        t, c = time.perf_counter(), time.process_time()
        aco = solve_aco(graph, RouteParams(seed=seed))
        times.append(time.perf_counter() - t)
        cpus.append(time.process_time() - c)
        ratios.append(aco.energy_j / lkh.energy_j)
        transit.append((aco.energy_j - const) / (lkh.energy_j - const))
        print(f"ACO seed {seed}: {aco.energy_j / 3600:.3f} Wh = {ratios[-1]:.4f} x LKH (transit legs "
              f"{transit[-1]:.4f} x), {aco.iterations} iterations, {times[-1]:.2f} s wall, {cpus[-1]:.2f} s CPU")
    print(f"ACO median {statistics.median(ratios):.4f} x LKH (worst {max(ratios):.4f}; transit median "
          f"{statistics.median(transit):.4f}, worst {max(transit):.4f}), median {statistics.median(times):.2f} s wall, "
          f"{statistics.median(cpus):.2f} s CPU")
    if sparse:
        # The sparse leg set of big sites on the same views: each node's graph_neighbours nearest legs,
        # the rest on demand; the same LKH (of every exact leg) as the reference.
        t, c = time.perf_counter(), time.process_time()
        small = build_energy_graph(views, collider, D_SAFE, model, home, dense_max_nodes=3)
        print(f"sparse graph: {small.n_legs} of {graph.n_legs} legs stored, {time.perf_counter() - t:.2f} s wall, "
              f"{time.process_time() - c:.2f} s CPU")
        for seed in range(seeds):
            t, c = time.perf_counter(), time.process_time()
            aco = solve_aco(small, RouteParams(seed=seed))
            print(f"ACO sparse seed {seed}: {aco.energy_j / 3600:.3f} Wh = {aco.energy_j / lkh.energy_j:.4f} x LKH, "
                  f"{aco.iterations} iterations, {time.perf_counter() - t:.2f} s wall, {time.process_time() - c:.2f} s CPU")
    route = solve_aco(graph, RouteParams(seed=0))
    sorties = plan_sorties(graph, route, RouteParams())
    summary = route_summary(route_table(graph, sorties, model), graph.home, model)
    print(f"route: {summary['n_images']} images, {summary['energy_wh']:.1f} Wh = {summary['battery_pct']:.0f} % of "
          f"one battery ({summary['battery_pct'] / summary['n_images']:.3f} %/image; paper: 617 images, 245 %, "
          f"0.397 %/image), {summary['n_sorties']} sorties, {summary['path_length_m'] / 1000:.2f} km")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--lkh-runs", type=int, default=1)
    ap.add_argument("--views", help="safe_viewpoints Parquet of a planned site (with --shell)")
    ap.add_argument("--shell", help="dsm_shell Zarr of the same site")
    ap.add_argument("--only-artifacts", action="store_true", help="skip the synthetic instances")
    ap.add_argument("--sparse", action="store_true", help="also solve each instance's sparse energy graph")
    args = ap.parse_args()

    views, collider, home = synthetic_instance(0, 2.0)
    model = EnergyModel.from_params(RouteParams())
    t = time.perf_counter()
    solve_aco(build_energy_graph(views.iloc[:40], collider, D_SAFE, model, home), RouteParams())
    print(f"warm-up (numba compile, or load from its cache): {time.perf_counter() - t:.2f} s")
    if args.views and args.shell:
        bench(f"pipeline artifacts {args.views}", *artifact_instance(args.views, args.shell), args.seeds,
              args.lkh_runs, args.sparse)
    if args.only_artifacts:
        print(f"\npeak memory (maxrss): {_peak_mb():.0f} MB")
        return
    bench("synthetic site (facade/roof/ground strips + point views)", views, collider, home,
          args.seeds, args.lkh_runs, args.sparse)
    bench("same site, sparser (about the paper's 617 images)", *synthetic_instance(0, 1.0), args.seeds,
          args.lkh_runs, args.sparse)
    bench("random 3D views, half in strips of 5", *random_instance(0, 1000), args.seeds, args.lkh_runs, args.sparse)
    bench("random 3D views, all point views", *random_instance(0, 1000, 0.0), args.seeds, args.lkh_runs,
          args.sparse)
    print(f"\npeak memory (maxrss): {_peak_mb():.0f} MB")


if __name__ == "__main__":
    main()
