"""Start, watch and stop the processes of a stack (octo-sitl, octo-autopilot, the bridge).

Each child runs in a session of its own (its own process group), so stopping it stops
everything it started. Their output is read by a thread per child: echoed with the
child's name as prefix when asked, and the last lines kept, so that a child that dies is
reported by name with what it said last. Stopping is SIGTERM to the group, a bounded
wait, then SIGKILL: no orphans, whatever state a child is in.
"""
from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TextIO

TAIL_LINES = 20
STOP_GRACE_S = 5.0


@dataclass
class ChildSpec:
    """A child process: a name for people and the command line."""

    name: str
    argv: Sequence[str]
    ready_tcp_port: int | None = None  # started when something accepts on 127.0.0.1:port
    env: dict[str, str] | None = None
    on_line: Callable[[str], None] | None = None  # called with each line the child prints


@dataclass
class Child:
    spec: ChildSpec
    proc: subprocess.Popen
    tail: deque = field(default_factory=lambda: deque(maxlen=TAIL_LINES))
    reader: threading.Thread | None = None

    @property
    def name(self) -> str:
        return self.spec.name

    def alive(self) -> bool:
        return self.proc.poll() is None


class ChildFailed(RuntimeError):
    """A child exited or never became ready; the message names it and quotes its last lines."""


def port_open(port: int, host: str = "127.0.0.1") -> bool:
    try:
        with socket.create_connection((host, port), timeout=0.2):
            return True
    except OSError:
        return False


def free_tcp_port(host: str = "127.0.0.1") -> int:
    """A TCP port nothing listens on now (the OS's pick)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def port_free(port: int, host: str = "127.0.0.1", kind: int = socket.SOCK_STREAM) -> bool:
    """True when nothing is bound to host:port (TCP or UDP).

    TCP binds with SO_REUSEADDR, as servers do: a connection left in TIME_WAIT does not keep
    a server from binding, a socket that listens does.
    """
    with socket.socket(socket.AF_INET, kind) as s:
        if kind == socket.SOCK_STREAM:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
            return True
        except OSError:
            return False


class Stack:
    """A set of children started in order and stopped together."""

    def __init__(self, echo: TextIO | None = sys.stderr) -> None:
        self.children: list[Child] = []
        self.echo = echo
        self._lock = threading.Lock()

    def _read(self, child: Child) -> None:
        assert child.proc.stdout is not None
        for raw in iter(child.proc.stdout.readline, b""):
            line = raw.decode(errors="replace").rstrip()
            child.tail.append(line)
            if child.spec.on_line is not None:
                child.spec.on_line(line)
            if self.echo is not None:
                with self._lock:
                    self.echo.write(f"[{child.name}] {line}\n")
                    self.echo.flush()

    def start(self, spec: ChildSpec, ready_timeout_s: float = 30.0) -> Child:
        """Start a child; with `ready_tcp_port`, wait (bounded) until it accepts connections."""
        env = dict(os.environ, PYTHONUNBUFFERED="1", **(spec.env or {}))
        proc = subprocess.Popen(list(spec.argv), stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, start_new_session=True, env=env)
        child = Child(spec, proc)
        child.reader = threading.Thread(target=self._read, args=(child,), daemon=True,
                                        name=f"read-{spec.name}")
        child.reader.start()
        self.children.append(child)
        if spec.ready_tcp_port is not None:
            deadline = time.monotonic() + ready_timeout_s
            while not port_open(spec.ready_tcp_port):
                if not child.alive():
                    raise self.failure(child, "exited before it was ready")
                if time.monotonic() > deadline:
                    raise self.failure(child, f"not accepting on port {spec.ready_tcp_port} "
                                               f"after {ready_timeout_s:g} s")
                time.sleep(0.05)
        return child

    def failure(self, child: Child, what: str) -> ChildFailed:
        if child.reader is not None:
            child.reader.join(timeout=0.5)
        rc = child.proc.poll()
        status = f" (exit code {rc})" if rc is not None else ""
        lines = "\n".join(f"    {line}" for line in child.tail) or "    (no output)"
        return ChildFailed(f"{child.name} {what}{status}; its last lines:\n{lines}")

    def check(self) -> None:
        """Raise ChildFailed naming the first child that has exited."""
        for child in self.children:
            if not child.alive():
                raise self.failure(child, "exited")

    def wait_any(self, timeout_s: float | None = None, poll_s: float = 0.1) -> Child | None:
        """Block until a child exits (returned) or the timeout passes (None)."""
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while deadline is None or time.monotonic() < deadline:
            for child in self.children:
                if not child.alive():
                    return child
            time.sleep(poll_s)
        return None

    def wait_exit(self, child: Child, bound_s: float, what: str, may_finish: tuple[Child, ...] = ()) -> None:
        """Block until `child` exits; ChildFailed if another child dies first (children in
        `may_finish` may end with exit code 0) or `child` is still running after `bound_s`."""
        deadline = time.monotonic() + bound_s
        while child.alive():
            time.sleep(0.2)
            for other in self.children:
                if other is child or other.alive() or (other in may_finish and other.proc.returncode == 0):
                    continue
                raise self.failure(other, f"exited during {what}")
            if time.monotonic() > deadline:
                raise ChildFailed(f"{child.name} did not finish {what} within {bound_s:.0f} s (hung?); "
                                  "its last lines:\n" + "\n".join(f"    {line}" for line in child.tail))

    def stop(self, grace_s: float = STOP_GRACE_S) -> None:
        """SIGTERM every child's process group, wait up to `grace_s`, then SIGKILL what is left."""
        for child in reversed(self.children):
            if child.alive():
                _signal_group(child.proc, signal.SIGTERM)
        deadline = time.monotonic() + grace_s
        for child in self.children:
            remaining = max(0.0, deadline - time.monotonic())
            try:
                child.proc.wait(timeout=remaining)
            except subprocess.TimeoutExpired:
                pass
        for child in self.children:
            _signal_group(child.proc, signal.SIGKILL)  # also reaps grandchildren left in the group
            try:
                child.proc.wait(timeout=2.0)
            except subprocess.TimeoutExpired:
                pass
            if child.reader is not None:
                child.reader.join(timeout=1.0)
            if child.proc.stdout is not None:
                child.proc.stdout.close()

    def __enter__(self) -> "Stack":
        return self

    def __exit__(self, *_: object) -> None:
        self.stop()


def _signal_group(proc: subprocess.Popen, sig: int) -> None:
    try:
        os.killpg(proc.pid, sig)
    except (ProcessLookupError, PermissionError):
        pass
