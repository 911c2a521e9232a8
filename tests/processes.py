"""Helpers for tests that start processes and sockets (a helper module, not tests)."""
from __future__ import annotations

import signal
import socket
import subprocess


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    """A port nothing uses on 127.0.0.1 now (the OS's pick), TCP or (SOCK_DGRAM) UDP."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def stop(proc: subprocess.Popen, sig: int = signal.SIGTERM) -> int:
    """Signal, wait (bounded), kill if needed; returns the exit code."""
    if proc.poll() is None:
        proc.send_signal(sig)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)
    return proc.returncode
