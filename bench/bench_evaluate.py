"""Evaluation benchmark (§4): evaluator time on the demo site, with the two baselines as plans.

The demo mesh (data/sites/demo/mesh.ply) with its ground-truth labels; the geometric and oblique
baselines are generated, adjusted on the safety shell, routed with the same energy graph and solver
(ACO with fewer iterations than the default, to keep the bench short; the evaluator does not depend on
the route's quality) and evaluated several times (median). Also times the baselines, the report HTML
and PNG, and prints the comparison (geometric as "the plan" vs oblique) and peak RSS.

    .venv/bin/python bench/bench_evaluate.py [--repeats 3] [--site data/sites/demo/mesh.ply] [--html report.html]
"""

from __future__ import annotations

import argparse
import resource
import time
from pathlib import Path

from benchlib import timed
from semplan_ops.route.aco import solve_route
from semplan_ops.evaluation.baselines import geometric_viewpoints, oblique_viewpoints
from semplan_ops.route.energy import EnergyModel, build_energy_graph
from semplan_ops.evaluation.evaluate import compare, evaluate_plan, surface_samples
from semplan_ops.core.mesh_io import load_mesh
from semplan_ops.core.params import CameraParams, ReportParams, RouteParams, SafetyParams, ViewpointParams
from semplan_ops.viewpoints.reconstructability import MeshRaycaster
from semplan_ops.evaluation.report import report_figures_png, report_json
from semplan_ops.evaluation.report_html import report_html
from semplan_ops.route.sorties import home_point, plan_sorties, route_summary, route_table
from semplan_ops.safety.shell import ShellCollider, adjust_viewpoints, build_dsm_shell


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--site", default="data/sites/demo/mesh.ply")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--html", type=Path, default=None, help="also write the report HTML here (for report_screenshot.py)")
    args = ap.parse_args()
    mesh = load_mesh(args.site)
    v, f, labels = mesh.vertices, mesh.faces, mesh.gt_labels
    vp, cam, rep, safety = ViewpointParams(), CameraParams(), ReportParams(), SafetyParams()
    route_params = RouteParams(aco_iterations=60, aco_stall_iterations=20)
    print(f"site {args.site}: {len(v)} vertices, {len(f)} faces, "
          f"area {mesh.face_areas().sum():.0f} m^2")
    shell = build_dsm_shell(v, f, safety.cell_size_m)
    collider = ShellCollider(shell)
    raycaster = MeshRaycaster(v, f)
    home = home_point(v, f, labels, shell)
    model = EnergyModel.from_params(route_params)

    t_samples, samples = timed(lambda: surface_samples(v, f, rep.samples_per_m2), args.repeats)
    print(f"surface samples: {len(samples[0])} at {rep.samples_per_m2} /m^2 in {t_samples * 1e3:.0f} ms")
    plans = {}
    for name, make in (("geometric", lambda: geometric_viewpoints(v, f, vp, cam, face_labels=labels)),
                       ("oblique", lambda: oblique_viewpoints(v, f, rep, vp, cam, labels, raycaster))):
        t_make, views = timed(make, args.repeats)
        adjusted = adjust_viewpoints(views, collider, safety)
        final = adjusted[adjusted["safety_status"] != "dropped"].reset_index(drop=True)
        t = time.perf_counter()
        graph = build_energy_graph(final, collider, safety.d_safe, model, home)
        sorties = plan_sorties(graph, solve_route(graph, route_params), route_params)
        route = route_table(graph, sorties, model)
        summary = route_summary(route, home, model)
        t_route = time.perf_counter() - t
        t_eval, ev = timed(lambda: evaluate_plan(v, f, labels, final, route, summary, vp, cam, rep, collider,
                                                 raycaster, samples), args.repeats)
        plans[name] = (final, route, ev)
        print(f"{name}: {len(views)} views generated in {t_make * 1e3:.0f} ms, {len(final)} after the shell "
              f"({(adjusted['safety_status'] == 'moved').sum()} moved); route {t_route:.1f} s "
              f"({summary['n_sorties']} sorties, {summary['energy_wh']:.1f} Wh)")
        print(f"  evaluate_plan: median {t_eval:.2f} s over {args.repeats} runs; coverage "
              + ", ".join(f"{c} {x:.3f}" for c, x in ev["coverage_by_class"].items())
              + f"; min clearance {ev['min_clearance_m']:.2f} m")
    _, _, geo = plans["geometric"]
    cmp = compare(geo, {"oblique": plans["oblique"][2]})
    print("\n".join(cmp["comparison_lines"]))
    final, route, _ = plans["geometric"]
    t_html, page = timed(lambda: report_html(geo, cmp, v, f, labels, final, route, "demo"), args.repeats)
    t_png, png = timed(lambda: report_figures_png(geo, cmp, v, f, labels, final, route), args.repeats)
    report_json(geo, cmp, {"evaluate": 0.0})
    if args.html:
        args.html.write_text(page)
    print(f"report_html: {t_html:.2f} s ({len(page) / 1e6:.1f} MB); report_figures_png: {t_png:.2f} s "
          f"({len(png) / 1e3:.0f} kB)")
    print(f"peak RSS {peak_rss_mb():.0f} MB")


if __name__ == "__main__":
    main()
