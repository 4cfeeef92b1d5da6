"""A warm planning process for `semplan plan` (issue 18: re-plan in seconds).

Half of a re-plan's wall time is the same fixed cost every time: importing Dagster, numpy, numba,
scipy, open3d, matplotlib and the planner (~5 s of CPU, ~600 MB). So the first `semplan plan` of a
checkout runs in its own process, as it always did, and then starts a worker in the background: a
process that imports all of that once and waits on a local socket. A later `semplan plan` with the
same Python, `sys.path` and source code connects, hands over its argument list, working folder,
environment and standard input / output / error, and the worker forks a child that runs the plan just
as the command would have. Each child starts from the worker's freshly imported state, so nothing of one
plan carries over to the next; plans of several sites can run at once, each in its own child.

The command waits for the child and exits with its status. Ctrl-C, SIGTERM and SIGHUP are passed on to
the child, and a command that goes away (killed) takes its plan with it. The worker answers only
processes of its own user (SO_PEERCRED), serves only the code it imported (the socket's name carries a
hash of the interpreter and its environment, `sys.path`, the settings read at import and every source file, so edited code
gets a new worker), and exits after `SEMPLAN_WORKER_IDLE_S` seconds (default 600) without a plan.
`SEMPLAN_WORKER=0` turns it off: every plan then runs in its own process.

This module is the command's side (find a worker, hand a plan over, start one) and imports only the
standard library, so the command pays nothing for finding a worker; the worker itself is
`semplan_dag.worker_process`.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.util
import json
import os
import signal
import socket
import struct
import subprocess
import sys
from pathlib import Path

#: Packages whose source files make up the code a plan is resolved from.
PACKAGES = ("semplan_ops", "semplan_dag")
#: Settings of the worker itself: they do not change what a plan computes.
WORKER_SETTINGS = ("SEMPLAN_WORKER", "SEMPLAN_WORKER_IDLE_S")
#: Environment variables read when the libraries are imported (threads, JIT, plotting back end).
_IMPORT_ENV = ("NUMBA_", "OMP_", "OPENBLAS_", "MKL_", "MPL", "PYTHON")
DEFAULT_IDLE_S = 600.0
#: How long a command waits for a worker still warming up before it plans by itself, s.
READY_TIMEOUT_S = 60.0
READY = b"\x01"
HEADER = struct.Struct("!Q")
INT = struct.Struct("!i")


@functools.cache
def source_tree_hash() -> str:
    """sha256 (16 hex) of every .py file of semplan_ops and semplan_dag (paths and bytes), read once per
    process."""
    h = hashlib.sha256()
    for package in PACKAGES:
        root = Path(importlib.util.find_spec(package).origin).parent
        for path in sorted(root.rglob("*.py")):
            h.update(str(path.relative_to(root)).encode())
            h.update(path.read_bytes())
    return h.hexdigest()[:16]


def enabled() -> bool:
    return os.environ.get("SEMPLAN_WORKER", "1") != "0" and hasattr(os, "pidfd_open") \
        and hasattr(socket, "send_fds") and sys.platform.startswith("linux")


def idle_seconds() -> float:
    raw = os.environ.get("SEMPLAN_WORKER_IDLE_S", "")
    try:
        value = float(raw) if raw else DEFAULT_IDLE_S
    except ValueError:
        value = DEFAULT_IDLE_S
    return value if value > 0 else DEFAULT_IDLE_S


def address() -> str:
    """The worker's socket, in Linux's abstract namespace (no file to clean up): named by the user and a
    hash of the interpreter and its environment, `sys.path` (without the script's own folder, which differs between `semplan`
    and `python -m semplan_dag.cli`), the import-time settings and the source code."""
    env = sorted((k, v) for k, v in os.environ.items() if k.startswith(_IMPORT_ENV))
    blob = json.dumps([os.path.realpath(sys.executable), sys.prefix, sys.path[1:], env, source_tree_hash()])
    return f"\0semplan-worker-{os.getuid()}-{hashlib.sha256(blob.encode()).hexdigest()[:24]}"


def _connect(request: dict) -> socket.socket | None:
    """Send `request` and this process's standard streams to the worker of this code -> the connection;
    None when no worker is listening."""
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        sock.connect(address())
        # the request goes only once the worker has taken the connection (after its warm-up): a command
        # that gave up waiting and planned by itself leaves nothing behind for the worker to run as well
        sock.settimeout(READY_TIMEOUT_S)
        if sock.recv(1) != READY:
            raise OSError("the worker closed the connection")
        sock.settimeout(None)
        payload = json.dumps(request).encode()
        socket.send_fds(sock, [HEADER.pack(len(payload))], [0, 1, 2])
        sock.sendall(payload)
    except OSError:
        sock.close()
        return None
    return sock


def delegate(argv: list[str]) -> int | None:
    """Run `semplan <argv>` in a worker of this code, when one is listening: -> the plan's exit status;
    None when there is none (or it refused), so the caller runs the plan itself."""
    if not enabled():
        return None
    sock = _connect({"argv": argv, "cwd": os.getcwd(), "env": dict(os.environ)})
    if sock is None:
        return None
    pid = recv_int(sock)
    if pid is None or pid <= 0:
        sock.close()
        return None

    def forward(signum, _frame) -> None:
        try:
            os.kill(pid, signum)
        except ProcessLookupError:
            pass

    for signum in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(signum, forward)
    try:
        status = recv_int(sock)
    finally:
        sock.close()
    if status is None:
        print("semplan: error: the planning worker stopped before the plan ended; run the plan again "
              "(SEMPLAN_WORKER=0 plans without it)", file=sys.stderr)
        return 1
    return status


def control(command: str) -> dict | None:
    """`status` or `stop` (finish the running plans, take no more, exit) the worker of this code ->
    {"pid", "served": plans forked so far, "running": pids of running plans}; None when none listens."""
    sock = _connect({"control": command})
    if sock is None:
        return None
    try:
        raw = recv_exact(sock, HEADER.unpack(recv_exact(sock, HEADER.size))[0])
    except OSError:
        return None
    finally:
        sock.close()
    return json.loads(raw)


def start_worker() -> None:
    """Start a worker of this process's code in the background (its own session, no terminal): it
    inherits this environment and `sys.path`, and exits at once when one is already listening."""
    if not enabled():
        return
    boot = ("import json, sys; sys.path[:] = json.loads(sys.argv[1]); "
            "from semplan_dag.worker_process import serve; serve()")
    subprocess.Popen([sys.executable, "-c", boot, json.dumps(sys.path)], stdin=subprocess.DEVNULL,
                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
                     close_fds=True)


def recv_exact(sock: socket.socket, n: int) -> bytes:
    chunks, left = [], n
    while left:
        chunk = sock.recv(min(left, 1 << 20))
        if not chunk:
            raise OSError("connection closed mid-request")
        chunks.append(chunk)
        left -= len(chunk)
    return b"".join(chunks)


def recv_int(sock: socket.socket) -> int | None:
    try:
        return INT.unpack(recv_exact(sock, INT.size))[0]
    except OSError:
        return None
