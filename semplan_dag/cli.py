"""`semplan` command line: plan, synth, ui."""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

from semplan_ops.core.errors import InputError, SemplanError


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


def resolve_target(target: str | None, site_name: str | None, params: str | None, sites_dir: Path, instance):
    """Map the CLI's positional argument to a SiteInputs (a site folder or registered site, a folder, a
    mesh file). Raises InputError when there is no such site, folder or mesh."""
    from semplan_dag.sites import SITE_NAME, SiteInputs, discover_sites, find_mesh

    sites = discover_sites(sites_dir, instance)
    if target is None:
        target = site_name or "demo"
    path = Path(target)
    if target in sites and not path.exists():
        site = sites[target]
    elif path.is_dir():
        mesh = find_mesh(path)
        if mesh is None:
            raise InputError(f"{path}: no mesh file (mesh.ply/.obj/.off/.glb/.gltf) in this folder")
        site = SiteInputs(site_name or path.resolve().name, mesh.resolve(), (path / "site.toml").resolve())
    elif path.is_file():
        name = site_name or (path.resolve().parent.name if path.stem == "mesh" else path.stem)
        site = SiteInputs(name, path.resolve(), (path.parent / "site.toml").resolve())
    else:
        known = ", ".join(sorted(sites)) or "none"
        raise InputError(f"{target}: no such site, folder or mesh file (sites under {sites_dir}: {known})")
    if params:
        if not Path(params).is_file():
            raise InputError(f"--params {params}: no such file")
        site = SiteInputs(site.name, site.mesh, Path(params).resolve())
    if not SITE_NAME.match(site.name):
        raise InputError(f"site name {site.name!r} must be letters, digits, '_', '-', '.' (use --site NAME)")
    return site


def check_output_folder(out: Path) -> None:
    """Refuse an output folder that cannot be written (read-only, or a file) before any planning work;
    nothing is created here."""
    probe = out
    while not probe.exists():
        if probe.parent == probe:
            break
        probe = probe.parent
    if probe.exists() and not probe.is_dir():
        raise InputError(f"--out {out}: {probe} is a file, not a folder; give a folder to write the mission into")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise InputError(f"--out {out}: {probe} is not writable; choose another output folder or fix its permissions")


def check_inputs(site, out: Path, instance):
    """Read what a plan starts from, before any planning work: the parameters (site.toml: UTF-8 TOML,
    every key known and in range, a geo-reference pyproj knows), the output folder, and the mesh (when it
    changed since it was last recorded; `load_mesh` refuses truncated or inconsistent files and meshes
    too small to plan). Returns the site's PlanParams; raises a SemplanError or OSError naming the file
    and what to do."""
    import dagster as dg
    import numpy as np
    from dagster._core.definitions.data_version import DATA_VERSION_TAG

    from semplan_dag.sites import SITE_MESH, mesh_version
    from semplan_ops.core.geodesy import LocalGeoref
    from semplan_ops.core.params import PlanParams

    params = PlanParams.from_toml(site.params_file)
    record = instance.get_latest_data_version_record(dg.AssetKey(SITE_MESH), is_source=True, partition_key=site.name)
    seen = record.asset_observation.tags.get(DATA_VERSION_TAG) if record and record.asset_observation else None
    if seen is None or seen != mesh_version(site.mesh):
        # the mesh reader (and trimesh) is imported only when the mesh is to be read
        from semplan_ops.core.mesh_io import load_mesh

        load_mesh(site.mesh, params.mesh)
    # the CRS / origin are read as the mission step reads them (the mesh origin only shifts coordinates)
    LocalGeoref.from_site(params.site, np.zeros(3))
    check_output_folder(out)
    return params


def cmd_plan(args) -> int:
    _setup_home()
    import dagster as dg

    from semplan_dag.deploy import tune_plan_process_storage

    tune_plan_process_storage()

    from semplan_dag.sites import discover_sites

    sites_dir = Path(args.sites_dir)
    instance = dg.DagsterInstance.get()

    def out_of(site) -> Path:
        return Path(args.out) if args.out and not args.all else Path("out") / site.name

    try:
        if args.all:
            targets = list(discover_sites(sites_dir, instance).values())
            if not targets:
                return _fail(f"no sites under {sites_dir}")
        else:
            targets = [resolve_target(args.target, args.site, args.params, sites_dir, instance)]
        params = {site.name: check_inputs(site, out_of(site), instance) for site in targets}
    except (SemplanError, OSError) as exc:
        return _fail(str(exc))

    from semplan_dag.export import export_site, summary_lines
    from semplan_dag.uptodate import (changed_sources, is_up_to_date, plan_state, record_export, record_plan,
                                      recorded_export)

    status, defs = 0, None
    for site in targets:
        print(f"planning site {site.name} ({site.mesh})")
        t0 = time.perf_counter()
        state = plan_state(site, args.artifacts, str(sites_dir)) if not args.until else None
        if state is not None and is_up_to_date(instance, site, state):
            print("  everything up to date; nothing re-materialised")
        else:
            if defs is None:
                from semplan_dag.definitions import build_definitions

                defs = build_definitions(sites_dir=str(sites_dir), artifacts_dir=args.artifacts)
            from semplan_dag.planner import plan_site

            changed = changed_sources(instance, site, state) if state is not None else None
            run = plan_site(defs, instance, site, progress_line, until=args.until, changed=changed,
                            lane_command=_lane_command(args, site) if lanes_enabled() else None)
            if not run.success:
                # what did materialise (e.g. the plan and report when only the mission files were refused)
                # is still exported below; the exit status says the plan is incomplete
                status = _fail(f"site {site.name}: {run.error}")
            elif not run.planned:
                print("  everything up to date; nothing re-materialised")
            if state is not None:
                record_plan(instance, site, state if run.success else None)
        out = out_of(site)
        try:
            done = export_site(args.artifacts, site, out, params[site.name].camera,
                               previous=recorded_export(instance, site, out))
        except (SemplanError, OSError) as exc:
            status = _fail(f"site {site.name}: export to {out} failed: {exc}")
            continue
        record_export(instance, site, out, done.record)
        for line in summary_lines(args.artifacts, site, done, out):
            print(line)
        print(f"  done in {time.perf_counter() - t0:.1f} s -> {out}/")
    return status


def progress_line(step: str, seconds: float, state: str) -> None:
    print(f"  {step:<24} {seconds:8.2f} s  {state}", flush=True)


def lanes_enabled() -> bool:
    """Whether a plan runs the report's references in a second process beside the plan (`planner.lane_schedule`):
    SEMPLAN_LANES=1 or 0; by default when the warm worker is on (the lane then starts in it at once, not
    with a second Python start-up of its own)."""
    setting = os.environ.get("SEMPLAN_LANES", "")
    if setting in ("0", "1"):
        return setting == "1"
    from semplan_dag.worker import enabled

    return enabled()


def _lane_command(args, site) -> list[str]:
    return [sys.executable, "-m", "semplan_dag.cli", "lane", site.name, "--sites-dir", args.sites_dir,
            "--artifacts", args.artifacts]


def cmd_lane(args) -> int:
    """A lane of `semplan plan` (`planner.run_lane`): set up, then run each request line read from stdin,
    printing its result line, until stdin ends; a failed request ends the lane."""
    _setup_home()
    import dagster as dg

    from semplan_dag.definitions import build_definitions
    from semplan_dag.deploy import tune_plan_process_storage
    from semplan_dag.planner import print_lane_result, run_lane

    tune_plan_process_storage()
    defs = build_definitions(sites_dir=args.sites_dir, artifacts_dir=args.artifacts)
    instance = dg.DagsterInstance.get()
    for request in sys.stdin:
        if not request.strip():
            continue
        result = run_lane(defs, instance, args.site, json.loads(request))
        print_lane_result(result)
        if not result["success"]:
            return 1
    return 0


def cmd_synth(args) -> int:
    from semplan_ops.core.params import SynthParams
    from semplan_ops.synthetic.generator import generate_site, write_site

    try:
        overrides = {k: v for k, v in (("size_m", args.size), ("n_buildings", args.buildings),
                                       ("style", args.style)) if v is not None}
        params = SynthParams(**overrides, randomise=args.randomise, utm_offsets=args.utm)
        site = generate_site(args.seed, params)
        path = write_site(site, Path(args.out), Path(args.out).name)
    except (SemplanError, OSError) as exc:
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


def cmd_worker(args) -> int:
    from semplan_dag import worker

    if not worker.enabled():
        print("the planning worker is turned off here (SEMPLAN_WORKER=0, or not Linux)")
        return 0
    reply = worker.control(args.action)
    if reply is None:
        print("no planning worker of this code is listening")
        return 0
    running = ", ".join(map(str, reply["running"])) or "none"
    verb = "stopping" if args.action == "stop" else "listening"
    print(f"planning worker {reply['pid']} {verb}: {reply['served']} plans served, running: {running}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    from semplan_ops.core.params import SYNTH_STYLES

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
    lane = sub.add_parser("lane", help=argparse.SUPPRESS)
    lane.add_argument("site")
    lane.add_argument("--sites-dir", required=True)
    lane.add_argument("--artifacts", required=True)
    lane.set_defaults(func=cmd_lane)
    work = sub.add_parser("worker", help="the warm planning process that later plans run in")
    work.add_argument("action", choices=("status", "stop"),
                      help="status: is one listening; stop: let the running plans finish, then exit")
    work.set_defaults(func=cmd_worker)
    return parser


def main(argv: list[str] | None = None) -> int:
    """`semplan <argv>` in this process. Run as the command (`argv` None), a plan goes to a warm worker
    of this code when one is listening (`semplan_dag.worker`), and the first plan without one starts one
    in the background."""
    if argv is None and sys.argv[1:2] in (["plan"], ["lane"]):
        from semplan_dag import worker

        status = worker.delegate(sys.argv[1:])
        if status is not None:
            return status
        if sys.argv[1] == "plan":
            worker.start_worker()
    args = build_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
