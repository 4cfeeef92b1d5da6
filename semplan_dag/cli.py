"""`semplan` command line: plan, synth, ui."""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path
from semplan_ops.core.errors import InputError, ParameterError
from semplan_ops.core.params import SYNTH_STYLES


def _setup_home() -> None:
    """DAGSTER_HOME defaults to .semplan/dagster under the working directory."""
    home = Path(os.environ.setdefault("DAGSTER_HOME", str(Path(".semplan/dagster").resolve())))
    home.mkdir(parents=True, exist_ok=True)
    config = home / "dagster.yaml"
    if not config.exists():
        from semplan_dag.deploy import write_instance_config

        write_instance_config(config)


def _fail(message: str) -> int:
    print(f"semplan: error: {message}", file=sys.stderr)
    return 2


def resolve_target(target: str | None, site_name: str | None, params: str | None, sites_dir: Path):
    """Map the CLI's positional argument to a SiteInputs, registering external meshes."""
    from semplan_dag.sites import SITE_NAME, SiteInputs, discover_sites, find_mesh, register_site

    sites = discover_sites(sites_dir)
    if target is None:
        target = site_name or "demo"
    path = Path(target)
    if target in sites and not path.exists():
        site = sites[target]
    elif path.is_dir():
        mesh = find_mesh(path)
        if mesh is None:
            raise FileNotFoundError(f"{path}: no mesh file (mesh.ply/.obj/.off/.glb/.gltf) in this folder")
        site = SiteInputs(site_name or path.resolve().name, mesh.resolve(), (path / "site.toml").resolve())
    elif path.is_file():
        name = site_name or (path.resolve().parent.name if path.stem == "mesh" else path.stem)
        site = SiteInputs(name, path.resolve(), (path.parent / "site.toml").resolve())
    else:
        known = ", ".join(sorted(sites)) or "none"
        raise FileNotFoundError(f"{target}: no such site, folder or mesh file (sites under {sites_dir}: {known})")
    if params:
        if not Path(params).is_file():
            raise FileNotFoundError(f"--params {params}: no such file")
        site = SiteInputs(site.name, site.mesh, Path(params).resolve())
    if not SITE_NAME.match(site.name):
        raise ValueError(f"site name {site.name!r} must be letters, digits, '_', '-', '.' (use --site NAME)")
    known = sites.get(site.name)
    if known is None or known.mesh.resolve() != site.mesh.resolve() or known.params_file.resolve() != site.params_file.resolve():
        register_site(site.name, site.mesh, site.params_file)
    return site


def cmd_plan(args) -> int:
    _setup_home()
    import dagster as dg

    from semplan_dag.definitions import build_definitions
    from semplan_dag.export import export_site, summary_lines
    from semplan_dag.planner import plan_site
    from semplan_dag.sites import discover_sites
    from semplan_ops.core.mesh_io import load_mesh
    from semplan_ops.core.params import PlanParams

    sites_dir = Path(args.sites_dir)
    try:
        if args.all:
            targets = list(discover_sites(sites_dir).values())
            if not targets:
                return _fail(f"no sites under {sites_dir}")
        else:
            targets = [resolve_target(args.target, args.site, args.params, sites_dir)]
        for site in targets:
            params = PlanParams.from_toml(site.params_file)
            load_mesh(site.mesh, params.mesh)
    except (ParameterError, InputError, FileNotFoundError, ValueError) as exc:
        return _fail(str(exc))

    defs = build_definitions(sites_dir=str(sites_dir), artifacts_dir=args.artifacts)
    instance = dg.DagsterInstance.get()
    status = 0
    for site in targets:
        print(f"planning site {site.name} ({site.mesh})")
        t0 = time.perf_counter()

        def progress(step: str, seconds: float, state: str) -> None:
            print(f"  {step:<24} {seconds:8.2f} s  {state}", flush=True)

        run = plan_site(defs, instance, site, progress, until=args.until)
        if not run.success:
            # what did materialise (e.g. the plan and report when only the mission files were refused)
            # is still exported below; the exit status says the plan is incomplete
            status = _fail(f"site {site.name}: {run.error}")
        elif not run.planned:
            print("  everything up to date; nothing re-materialised")
        out = Path(args.out) if args.out and not args.all else Path("out") / site.name
        try:
            written = export_site(args.artifacts, site, out)
        except (OSError, ValueError) as exc:
            status = _fail(f"site {site.name}: export to {out} failed: {exc}")
            continue
        for line in summary_lines(args.artifacts, site, written, out):
            print(line)
        print(f"  done in {time.perf_counter() - t0:.1f} s -> {out}/")
    return status


def cmd_synth(args) -> int:
    from semplan_ops.core.params import SynthParams
    from semplan_ops.synthetic.generator import generate_site, write_site

    try:
        overrides = {k: v for k, v in (("size_m", args.size), ("n_buildings", args.buildings),
                                       ("style", args.style)) if v is not None}
        params = SynthParams(**overrides, randomise=args.randomise, utm_offsets=args.utm)
        site = generate_site(args.seed, params)
        path = write_site(site, Path(args.out), Path(args.out).name)
    except (ParameterError, ValueError, OSError) as exc:
        return _fail(str(exc))
    roofs = ", ".join(f"{n} {r}" for r, n in sorted(Counter(b.roof for b in site.buildings).items()))
    print(f"wrote synthetic site (style {params.style}, seed {args.seed}) to {path}: {len(site.faces)} faces, "
          f"{len(site.buildings)} buildings ({roofs}), {len(site.waters)} water bodies, {len(site.trees)} trees")
    if site.dropped:
        print("  did not fit: " + ", ".join(f"{n} {k}" for k, n in site.dropped.items()))
    return 0


def cmd_ui(args) -> int:
    _setup_home()
    workspace = Path(__file__).resolve().parent.parent / "workspace.yaml"
    if not workspace.exists():
        workspace = Path("workspace.yaml")
    cmd = [sys.executable, "-m", "dagster", "dev", "-w", str(workspace), "-h", "127.0.0.1", "-p", str(args.port)]
    print("starting the Dagster UI on http://127.0.0.1:%d (Ctrl-C to stop)" % args.port)
    return subprocess.call(cmd)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="semplan", description="Semantic UAV photo-mission planner.")
    sub = parser.add_subparsers(dest="command", required=True)
    plan = sub.add_parser("plan", help="plan a site (default: the bundled demo site)")
    plan.add_argument("target", nargs="?", help="site name, site folder or mesh file")
    plan.add_argument("--site", help="site (partition) name; default: the folder or file name")
    plan.add_argument("--params", help="site.toml to use instead of the one beside the mesh")
    plan.add_argument("--out", help="output folder (default out/<site>/)")
    plan.add_argument("--all", action="store_true", help="plan every site under --sites-dir")
    plan.add_argument("--until", action="append", metavar="ASSET",
                      help="only materialise this asset and what it needs (repeatable), e.g. plane_segments")
    plan.add_argument("--sites-dir", default=os.environ.get("SEMPLAN_SITES_DIR", "data/sites"))
    plan.add_argument("--artifacts", default=os.environ.get("SEMPLAN_ARTIFACTS", ".semplan/artifacts"))
    plan.set_defaults(func=cmd_plan)
    synth = sub.add_parser("synth", help="generate a synthetic site")
    synth.add_argument("--seed", type=int, required=True)
    synth.add_argument("--out", required=True, help="site folder to write (mesh.ply + site.toml)")
    synth.add_argument("--size", type=float, help="site edge length, m")
    synth.add_argument("--buildings", type=int, help="number of buildings (style suburb)")
    synth.add_argument("--style", choices=SYNTH_STYLES, help="site layout (default suburb)")
    synth.add_argument("--randomise", action="store_true",
                       help="domain randomisation: palette, shading, resolution, noise, slope, tree shapes")
    synth.add_argument("--utm", action="store_true", help="write the mesh in UTM coordinates (crs in site.toml)")
    synth.set_defaults(func=cmd_synth)
    ui = sub.add_parser("ui", help="start the Dagster UI on 127.0.0.1")
    ui.add_argument("--port", type=int, default=3000)
    ui.set_defaults(func=cmd_ui)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
