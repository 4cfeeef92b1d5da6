"""The planning worker process (`semplan_dag.worker` describes it): import everything once, then fork one
child per plan a command hands over, run the CLI in it with the command's streams, folder and environment,
and report its exit status."""

from __future__ import annotations

import importlib
import json
import os
import selectors
import signal
import socket
import struct
import sys

from semplan_dag.worker import HEADER, INT, READY, address, idle_seconds, recv_exact, source_tree_hash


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
    from semplan_dag.deploy import load_migration_scripts_once

    for module in pkgutil.walk_packages(semplan_ops.__path__, "semplan_ops."):
        importlib.import_module(module.name)
    # what the assets import inside their bodies and the libraries import on first use (skops alone ~2 s)
    for name in ("matplotlib.figure", "open3d", "plotly.graph_objects", "plotly.io", "pyarrow.dataset",
                 "pyarrow.parquet", "sklearn.ensemble", "skops.io", "tabulate", "zarr", "PIL.Image"):
        importlib.import_module(name)
    sys.modules["PIL.Image"].init()
    # the first plot of a process loads matplotlib's fonts and text machinery (~0.5 s): the children start
    # with them loaded (every plan draws the UI previews of its tables)
    import pandas as pd

    from semplan_dag.previews import preview_metadata

    preview_metadata(pd.DataFrame({"x": [0.0, 1.0], "y": [0.0, 1.0], "class": ["building", "ground"], "sortie": [1, 1]}))

    @dg.asset
    def warm_up_asset() -> int:
        return 1

    # the children inherit the loaded migration scripts; they keep their event-log connections themselves
    load_migration_scripts_once()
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
            conn.sendall(READY)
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
                conn.sendall(HEADER.pack(len(reply)) + reply)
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
                conn.sendall(INT.pack(pid))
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
            conn.sendall(INT.pack(code if code >= 0 else 128 - code))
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
        header, fds, _, _ = socket.recv_fds(conn, HEADER.size, 3)
        if len(header) != HEADER.size or len(fds) != 3:
            raise ValueError("short request")
        request = json.loads(recv_exact(conn, HEADER.unpack(header)[0]))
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
