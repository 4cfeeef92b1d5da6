"""Open a report.html in headless Chromium, save a screenshot and check the page for script errors.

    .venv/bin/python bench/report_screenshot.py out/demo/report.html [--png report.png] [--timeout 120]

Two Chromium runs: `--dump-dom` (after a virtual-time budget, so plotly has drawn) to read the page's
markers (semplan_ops.evaluation.report sets data-report-errors on script errors and data-report-ready="1" when
every figure is drawn), and `--screenshot`. Exit status 0 when the page is ready without errors, 1
otherwise, 2 when no Chromium is installed (Debian: `apt-get install -y chromium`).
"""

from __future__ import annotations

import argparse
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--enable-unsafe-swiftshader", "--use-angle=swiftshader", "--hide-scrollbars")
#: Virtual time (ms) the page gets before the DOM dump / screenshot.
BUDGET_MS = 20000


def chromium() -> str | None:
    """Path of a Chromium binary, or None."""
    for name in ("chromium", "chromium-browser", "google-chrome"):
        path = shutil.which(name)
        if path:
            return path
    return None


def check_report(html_path: Path, png_path: Path, timeout_s: float = 120.0, window=(1400, 1800)) -> dict:
    """Render html_path; returns {"ready": bool, "errors": str, "console_errors": [str], "png": path}."""
    exe = chromium()
    if exe is None:
        raise FileNotFoundError("no chromium found: apt-get install -y chromium")
    url = html_path.resolve().as_uri()
    with tempfile.TemporaryDirectory(prefix="semplan-chromium-") as profile:
        common = [exe, *FLAGS, f"--user-data-dir={profile}", f"--window-size={window[0]},{window[1]}",
                  f"--virtual-time-budget={BUDGET_MS}"]
        dom = subprocess.run([*common, "--enable-logging=stderr", "--v=0", "--dump-dom", url],
                             capture_output=True, text=True, timeout=timeout_s)
        shot = subprocess.run([*common, f"--screenshot={png_path.resolve()}", url],
                              capture_output=True, text=True, timeout=timeout_s)
    head = re.search(r"<html[^>]*>", dom.stdout)
    tag = head.group(0) if head else ""
    errors = re.search(r'data-report-errors="([^"]*)"', tag)
    console = [ln for ln in dom.stderr.splitlines() if "CONSOLE" in ln and ("Error" in ln or "error" in ln)]
    return {"ready": 'data-report-ready="1"' in tag, "errors": errors.group(1) if errors else "",
            "console_errors": console, "png": str(png_path), "screenshot_rc": shot.returncode,
            "png_exists": png_path.exists()}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("html", type=Path)
    ap.add_argument("--png", type=Path, default=None)
    ap.add_argument("--timeout", type=float, default=120.0)
    args = ap.parse_args()
    png = args.png or args.html.with_suffix(".png")
    try:
        res = check_report(args.html, png, args.timeout)
    except FileNotFoundError as exc:
        print(exc, file=sys.stderr)
        return 2
    for k, v in res.items():
        print(f"{k}: {v}")
    return 0 if res["ready"] and not res["errors"] and not res["console_errors"] and res["png_exists"] else 1


if __name__ == "__main__":
    sys.exit(main())
