"""The warm planning worker (`semplan_dag.worker`): after the first `semplan plan`, later plans of the same
code run in a child forked from a process that has imported everything already, and end exactly as a plan
in its own process would: same output, same exit status, signals passed on, a killed command takes its
plan with it, and edited code never runs in a worker of the old code.

Every command runs a snapshot of the packages (PYTHONPATH), so the test can edit that code without
touching the working tree; the worker is stopped (or killed) at the end.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]

pytestmark = pytest.mark.skipif(not (sys.platform.startswith("linux") and hasattr(os, "pidfd_open")),
                                reason="the planning worker needs Linux (abstract sockets, pidfds)")


def _cli(env: dict, cwd: Path, *args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "semplan_dag.cli", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=timeout)


def _status(env: dict, cwd: Path) -> dict | None:
    """`semplan worker status` -> {"pid", "served", "running": [pids]}; None when none listens."""
    said = _cli(env, cwd, "worker", "status", timeout=60).stdout
    found = re.search(r"planning worker (\d+) listening: (\d+) plans served, running: (.*)", said)
    if found is None:
        return None
    running = [] if found[3].strip() == "none" else [int(p) for p in found[3].split(", ")]
    return {"pid": int(found[1]), "served": int(found[2]), "running": running}


def _until(what: str, check, timeout: float = 120.0):
    t = time.monotonic()
    while time.monotonic() - t < timeout:
        if value := check():
            return value
        time.sleep(0.3)
    raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")


@pytest.fixture(scope="module")
def planner(tmp_path_factory, make_site, small_site_params):
    """A code snapshot, a tiny site, the commands' environment (worker on), and a first plan that starts
    the worker; stops the worker at the end."""
    root = tmp_path_factory.mktemp("worker")
    code = root / "code"
    for package in ("semplan_ops", "semplan_dag"):
        shutil.copytree(REPO / package, code / package, ignore=shutil.ignore_patterns("__pycache__"))
    make_site(root / "sites", "tiny", 21, small_site_params)
    env = {**os.environ, "PYTHONPATH": str(code), "SEMPLAN_WORKER": "1", "SEMPLAN_WORKER_IDLE_S": "300",
           "DAGSTER_HOME": str(root / "home"), "SEMPLAN_SITES_DIR": str(root / "sites"),
           "SEMPLAN_ARTIFACTS": str(root / "artifacts"), "SEMPLAN_MODEL_TREES": "10",
           "SEMPLAN_MODEL_SEEDS": "9101", "SEMPLAN_MODEL_TILE_M": "100"}
    first = _cli(env, root, "plan", "tiny", "--until", "proxy_mesh", "--out", str(root / "out"))
    assert first.returncode == 0, first.stderr
    worker = _until("the worker to listen", lambda: _status(env, root))
    yield env, root, code, worker
    _cli(env, root, "worker", "stop")
    try:
        os.kill(worker["pid"], signal.SIGKILL)
    except ProcessLookupError:
        pass


def test_a_plan_in_the_worker_prints_and_exits_as_one_in_its_own_process(planner):
    env, root, _, worker = planner
    args = ("plan", "tiny", "--until", "proxy_mesh", "--out", str(root / "out"))
    alone = _cli({**env, "SEMPLAN_WORKER": "0"}, root, *args)
    served = _cli(env, root, *args)
    assert served.returncode == alone.returncode == 0
    timeless = lambda text: re.sub(r"done in [0-9.]+ s", "done in - s", text)  # noqa: E731
    assert timeless(served.stdout) == timeless(alone.stdout) and "nothing re-materialised" in served.stdout
    assert served.stderr == alone.stderr

    missing = root / "missing.toml"
    bad = _cli(env, root, "plan", "tiny", "--params", str(missing))
    assert bad.returncode == 2
    assert bad.stderr == f"semplan: error: --params {missing}: no such file\n"
    after = _status(env, root)
    assert after["pid"] == worker["pid"] and after["served"] >= worker["served"] + 2


def _running_plan(env: dict, root: Path) -> tuple[subprocess.Popen, int]:
    """A full plan of the tiny site started in the worker -> (the command, the pid of the plan's child)."""
    before = _status(env, root)
    proc = subprocess.Popen([sys.executable, "-m", "semplan_dag.cli", "plan", "tiny", "--out", str(root / "out")],
                            cwd=root, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    child = _until("the plan to run in the worker", lambda: (s := _status(env, root)) and s["served"] > before["served"]
                   and s["running"] and s["running"][-1])
    assert child != proc.pid
    return proc, child


def test_signals_and_kill_of_the_command_end_its_plan(planner):
    env, root, _, _ = planner
    # a signal to the command reaches its plan: SIGTERM (as SIGINT and SIGHUP, the same forwarding) ends
    # the child at once, and the command exits with the child's status (SIGINT's effect depends on where
    # Dagster is when it lands: a failed step, or KeyboardInterrupt)
    proc, child = _running_plan(env, root)
    proc.send_signal(signal.SIGTERM)
    proc.communicate(timeout=120)
    assert proc.returncode == 128 + signal.SIGTERM
    _until("the signalled plan to end", lambda: child not in _status(env, root)["running"], timeout=60)

    proc, child = _running_plan(env, root)
    proc.kill()
    proc.wait(timeout=30)
    _until("the killed command's plan to end", lambda: child not in _status(env, root)["running"], timeout=60)
    with pytest.raises(ProcessLookupError):
        os.kill(child, 0)


def test_edited_code_is_not_served_by_the_worker_of_the_old_code(planner):
    env, root, code, worker = planner
    module = code / "semplan_dag" / "export.py"
    module.write_text(module.read_text() + "\n# edited\n")
    assert _status(env, root) is None
    os.kill(worker["pid"], signal.SIGTERM)
