"""Interrupt an `octo-sim` command at a chosen point and look for what it left running (a helper
module for tests/test_interrupts.py and benchmarks/interrupts.py, not tests).

Every process of a trial inherits an environment variable naming the trial, so whatever it
started, even re-parented to init, is found in /proc afterwards. The command starts with
SIGINT at its default, as from a terminal, however the tests were started: a shell runs a
background job with SIGINT ignored, and a Python started so keeps ignoring it, which would
make Ctrl-C a no-op and the trial a test of nothing.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

TAG = "OCTO_INTERRUPT_TRIAL"
READY_BOUND_S = 120.0  # until the command's first line (imports, cold caches)
EXIT_BOUND_S = 60.0  # from the signal to the command's exit
GONE_BOUND_S = 5.0  # from its exit until every tagged process has gone


def tagged(tag: str) -> list[tuple[int, str]]:
    """(pid, command line) of every live process whose environment carries this trial's tag."""
    found = []
    needle = f"{TAG}={tag}".encode()
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            env = Path(f"/proc/{entry}/environ").read_bytes()
            if needle not in env.split(b"\0"):
                continue
            if Path(f"/proc/{entry}/stat").read_text().rsplit(")", 1)[1].split()[0] == "Z":
                continue  # a zombie has gone; only its parent's wait is missing
            cmd = Path(f"/proc/{entry}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue  # it exited meanwhile
        found.append((int(entry), cmd.strip()))
    return found


@dataclass
class Trial:
    """What one interrupted run did."""

    argv: list[str]
    delay_s: float
    returncode: int | None
    stderr: str
    left: list[tuple[int, str]]  # processes still running after the command exited

    @property
    def last_line(self) -> str:
        lines = [line for line in self.stderr.splitlines() if line.strip()]
        return lines[-1] if lines else ""


def default_sigint() -> None:
    """In a child before exec: SIGINT as a terminal's program gets it (Python then raises KeyboardInterrupt)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def interrupt(argv: list[str], ready_text: str, delay_s: float, workdir: Path, sig: int = signal.SIGINT) -> Trial:
    """Start `argv`, wait until its stderr shows `ready_text`, then `delay_s` more, send `sig`, and
    report its exit code, its stderr and what it left behind. Every wait is bounded; anything
    left is killed before returning."""
    tag = uuid.uuid4().hex
    err_path = workdir / f"stderr-{tag}.txt"
    env = dict(os.environ, **{TAG: tag})
    with err_path.open("w") as err:
        proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=err, stderr=subprocess.STDOUT, env=env,
                                cwd=workdir, preexec_fn=default_sigint)
    try:
        deadline = time.monotonic() + READY_BOUND_S
        while ready_text not in err_path.read_text(errors="replace"):
            if proc.poll() is not None or time.monotonic() > deadline:
                break
            time.sleep(0.05)
        time.sleep(delay_s)
        if proc.poll() is None:
            proc.send_signal(sig)
        try:
            proc.wait(timeout=EXIT_BOUND_S)
        except subprocess.TimeoutExpired:
            pass
        deadline = time.monotonic() + GONE_BOUND_S
        left = tagged(tag)
        while left and time.monotonic() < deadline:
            time.sleep(0.1)
            left = tagged(tag)
        return Trial(argv, delay_s, proc.poll(), err_path.read_text(errors="replace"), left)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
        for pid, _ in tagged(tag):
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass


def octo_sim(*args: str) -> list[str]:
    return [sys.executable, "-m", "gcs_tools.orchestrator.sim_cli", *args]
