"""End-to-end planning time of a site, stage by stage, through the in-process planner.

Usage: python bench/bench_pipeline.py [SITE_DIR] [--runs N]
Each run plans from scratch in a fresh state folder (the semantic model is trained once, in the first
run, and reused). Prints per-stage seconds (median over runs) and the total.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("site", nargs="?", default="data/sites/demo")
    ap.add_argument("--runs", type=int, default=1)
    args = ap.parse_args()
    site_dir = Path(args.site).resolve()
    with tempfile.TemporaryDirectory() as tmp:
        os.environ["DAGSTER_HOME"] = str(Path(tmp) / "dagster")
        os.environ["SEMPLAN_STATE_DIR"] = str(Path(tmp) / "state")
        Path(os.environ["DAGSTER_HOME"]).mkdir()
        (Path(os.environ["DAGSTER_HOME"]) / "dagster.yaml").write_text("telemetry:\n  enabled: false\n")
        import dagster as dg

        from semplan_dag.definitions import build_definitions
        from semplan_dag.planner import plan_site
        from semplan_dag.sites import SiteInputs

        instance = dg.DagsterInstance.get()
        model_artifacts = Path(tmp) / "model"
        per_stage: dict[str, list[float]] = {}
        totals = []
        for run in range(args.runs):
            artifacts = Path(tmp) / f"artifacts{run}"
            artifacts.mkdir()
            if run:
                (artifacts / "semantic_model").symlink_to(model_artifacts)
            defs = build_definitions(str(site_dir.parent), str(artifacts))
            site = SiteInputs(f"{site_dir.name}{run}", next(site_dir.glob("mesh.*")), site_dir / "site.toml")
            t0 = time.perf_counter()
            result = plan_site(defs, instance, site)
            totals.append(time.perf_counter() - t0)
            if not result.success:
                print(f"run {run}: FAILED {result.error}")
                return 1
            if run == 0 and (artifacts / "semantic_model").exists():
                (artifacts / "semantic_model").rename(model_artifacts)
                (artifacts / "semantic_model").symlink_to(model_artifacts)
            for step, seconds in result.stage_seconds.items():
                per_stage.setdefault(step, []).append(seconds)
        print(f"site {site_dir} ({args.runs} run(s); medians)")
        for step, values in per_stage.items():
            print(f"  {step:<24} {statistics.median(values):8.2f} s")
        print(f"  {'total (wall)':<24} {statistics.median(totals):8.2f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
