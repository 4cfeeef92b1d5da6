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

Only the standard library is imported here: the command pays nothing for finding a worker.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.util
import json
import os
import selectors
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
_READY = b"\x01"
_HEADER = struct.Struct("!Q")
_INT = struct.Struct("!i")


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
        if sock.recv(1) != _READY:
            raise OSError("the worker closed the connection")
        sock.settimeout(None)
        payload = json.dumps(request).encode()
        socket.send_fds(sock, [_HEADER.pack(len(payload))], [0, 1, 2])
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
    pid = _recv_int(sock)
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
        status = _recv_int(sock)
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
        raw = _recv_exact(sock, _HEADER.unpack(_recv_exact(sock, _HEADER.size))[0])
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
            "from semplan_dag.worker import serve; serve()")
    subprocess.Popen([sys.executable, "-c", boot, json.dumps(sys.path)], stdin=subprocess.DEVNULL,
                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
                     close_fds=True)


def warm_up() -> None:
    """Import what a plan imports (the asset definitions, the planner's libraries, the plotting
    libraries of the report), so a child has nothing left to import, and run one trivial asset on a
    throw-away instance: the first run of a process sets up Dagster's storage and execution machinery
    (~1 s), and a child should not pay for it."""
    import pkgutil
    import tempfile

    import dagster as dg
    import semplan_ops

    import semplan_dag.cli  # noqa: F401
    import semplan_dag.definitions  # noqa: F401
    import semplan_dag.export  # noqa: F401
    import semplan_dag.planner  # noqa: F401
    import semplan_dag.uptodate  # noqa: F401

    for module in pkgutil.walk_packages(semplan_ops.__path__, "semplan_ops."):
        importlib.import_module(module.name)
    # what the assets import inside their bodies and the libraries import on first use (skops alone ~2 s)
    for name in ("matplotlib.figure", "open3d", "plotly.graph_objects", "plotly.io", "pyarrow.dataset",
                 "pyarrow.parquet", "sklearn.ensemble", "skops.io", "tabulate", "zarr", "PIL.Image"):
        importlib.import_module(name)
    sys.modules["PIL.Image"].init()

    @dg.asset
    def warm_up_asset() -> int:
        return 1

    with tempfile.TemporaryDirectory(prefix="semplan-worker-") as home:
        dg.materialize([warm_up_asset], instance=dg.DagsterInstance.local_temp(home))


def serve() -> None:
    """The worker: bind the socket first (a second worker of the same code exits here), import, then fork
    one child per plan until idle for `idle_seconds()` or told to stop."""
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        listener.bind(address())
    except OSError:
        return
    listener.listen(64)
    code = source_tree_hash()
    warm_up()
    if source_tree_hash.__wrapped__() != code:
        # the code changed while importing: what was imported may be a mix; let the next plan start anew
        return
    _Worker(listener).run(idle_seconds())


class _Worker:
    """The worker's event loop over its socket, its children (pidfds) and their commands' connections."""

    def __init__(self, listener: socket.socket) -> None:
        self.listener = listener
        self.selector = selectors.DefaultSelector()
        self.selector.register(listener, selectors.EVENT_READ, ("accept", 0))
        #: pid -> (the command's connection, pidfd) of each running plan
        self.children: dict[int, tuple[socket.socket, int]] = {}
        self.served = 0
        self.stopping = False

    def run(self, idle: float) -> None:
        while True:
            events = self.selector.select(timeout=None if self.children else idle)
            if not self.children and (not events or self.stopping):
                return
            for key, _ in events:
                kind, pid = key.data
                if kind == "accept":
                    self._accept()
                elif kind == "child":
                    self._reap(pid)
                elif pid in self.children:
                    # the command went away (or broke the protocol): its plan goes with it
                    try:
                        gone = not key.fileobj.recv(1)
                    except OSError:
                        gone = True
                    self.selector.unregister(key.fileobj)
                    if gone:
                        os.kill(pid, signal.SIGTERM)
            if self.stopping and not self.children:
                return

    def _accept(self) -> None:
        conn, _ = self.listener.accept()
        try:
            conn.sendall(_READY)
        except OSError:
            conn.close()
            return
        request, fds = _read_request(conn)
        if request is None:
            conn.close()
        elif "control" in request:
            for fd in fds:
                os.close(fd)
            if request["control"] == "stop":
                self.stopping = True
                self.selector.unregister(self.listener)
                self.listener.close()
            reply = json.dumps({"pid": os.getpid(), "served": self.served,
                                "running": sorted(self.children)}).encode()
            try:
                conn.sendall(_HEADER.pack(len(reply)) + reply)
            except OSError:
                pass
            conn.close()
        else:
            # a child must not hold the other plans' connections open (their commands would not see this
            # worker's end close)
            inherited = [self.selector.fileno(), conn.fileno(),
                         *(fd for c, p in self.children.values() for fd in (c.fileno(), p))]
            if not self.stopping:
                inherited.append(self.listener.fileno())
            sys.stdout.flush(), sys.stderr.flush()
            pid = os.fork()
            if pid == 0:
                for fd in inherited:
                    os.close(fd)
                os._exit(_run_child(request, fds))
            for fd in fds:
                os.close(fd)
            self.served += 1
            pidfd = os.pidfd_open(pid)
            self.children[pid] = (conn, pidfd)
            self.selector.register(pidfd, selectors.EVENT_READ, ("child", pid))
            self.selector.register(conn, selectors.EVENT_READ, ("client", pid))
            try:
                conn.sendall(_INT.pack(pid))
            except OSError:
                os.kill(pid, signal.SIGTERM)

    def _reap(self, pid: int) -> None:
        conn, pidfd = self.children.pop(pid)
        _, status = os.waitpid(pid, 0)
        self.selector.unregister(pidfd)
        os.close(pidfd)
        if conn.fileno() in self.selector.get_map():
            self.selector.unregister(conn)
        code = os.waitstatus_to_exitcode(status)
        try:
            conn.sendall(_INT.pack(code if code >= 0 else 128 - code))
        except OSError:
            pass
        conn.close()


def _read_request(conn: socket.socket) -> tuple[dict | None, list[int]]:
    """One request from a command of this user -> (request, the command's stdin / stdout / stderr fds);
    (None, []) for another user's or a broken one."""
    creds = conn.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, struct.calcsize("3i"))
    if struct.unpack("3i", creds)[1] != os.getuid():
        return None, []
    conn.settimeout(10.0)
    fds: list[int] = []
    try:
        header, fds, _, _ = socket.recv_fds(conn, _HEADER.size, 3)
        if len(header) != _HEADER.size or len(fds) != 3:
            raise ValueError("short request")
        request = json.loads(_recv_exact(conn, _HEADER.unpack(header)[0]))
    except (OSError, ValueError):
        for fd in fds:
            os.close(fd)
        return None, []
    conn.settimeout(None)
    return request, fds


def _run_child(request: dict, fds: list[int]) -> int:
    """In the forked child: take over the command's standard streams, folder and environment, and run
    the CLI in process -> exit status."""
    import traceback

    for target, fd in enumerate(fds):
        os.dup2(fd, target)
        os.close(fd)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    for signum in (signal.SIGTERM, signal.SIGHUP, signal.SIGCHLD):
        signal.signal(signum, signal.SIG_DFL)
    os.chdir(request["cwd"])
    os.environ.clear()
    os.environ.update(request["env"])
    encoding = sys.stdout.encoding
    sys.stdin = open(0, closefd=False, encoding=encoding)
    sys.stdout = open(1, "w", buffering=1 if os.isatty(1) else -1, closefd=False, encoding=encoding)
    sys.stderr = open(2, "w", buffering=1, closefd=False, encoding=encoding, errors="backslashreplace")
    sys.argv = ["semplan", *request["argv"]]
    try:
        from semplan_dag.cli import main

        status = main(request["argv"])
    except SystemExit as exc:
        status = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    except KeyboardInterrupt:
        # as Python ends a process on an uncaught Ctrl-C: the traceback, and the status of SIGINT
        traceback.print_exc()
        status = 128 + signal.SIGINT
    except BaseException:  # noqa: BLE001 - the child must report any failure as a status, like a process
        traceback.print_exc()
        status = 1
    import atexit

    # what a process does at its end (the libraries' exit handlers, buffered output), then `os._exit`: the
    # worker's own state must not be torn down by a child
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except OSError:
            pass
    return int(status or 0)


def _recv_exact(sock: socket.socket, n: int) -> bytes:
    chunks, left = [], n
    while left:
        chunk = sock.recv(min(left, 1 << 20))
        if not chunk:
            raise OSError("connection closed mid-request")
        chunks.append(chunk)
        left -= len(chunk)
    return b"".join(chunks)


def _recv_int(sock: socket.socket) -> int | None:
    try:
        return _INT.unpack(_recv_exact(sock, _INT.size))[0]
    except OSError:
        return None
