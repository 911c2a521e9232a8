"""`octo-sim up`: everything starts, Ctrl-C leaves no process and no bound port, a dead child is named."""
from __future__ import annotations

import os
import re
import select
import signal
import socket
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager

import pytest

from gcs_tools.orchestrator.launcher import port_free
from gcs_tools.udp_listen import udp_messages
from interrupt_trials import TAG, default_sigint, tagged
from octo_core.ports import StackPorts

OCTO_SIM = [sys.executable, "-m", "gcs_tools.orchestrator.sim_cli"]  # octo-sim, from this interpreter

INSTANCE = 37  # away from a stack a developer may have up on the default ports


@contextmanager
def up(*extra: str) -> Iterator[tuple[subprocess.Popen, str]]:
    """`octo-sim up` on INSTANCE, with SIGINT as from a terminal; yields it and the tag every process
    it starts inherits (interrupt_trials.tagged finds them). Whatever is left is killed afterwards."""
    tag = uuid.uuid4().hex
    proc = subprocess.Popen([*OCTO_SIM, "up", "--instance", str(INSTANCE), *extra], env=dict(os.environ, **{TAG: tag}),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True,
                            preexec_fn=default_sigint)
    try:
        yield proc, tag
    finally:
        for pid, _ in tagged(tag):
            os.kill(pid, signal.SIGKILL)
        proc.wait(timeout=10)
        assert proc.stdout is not None
        proc.stdout.close()


def heard_on(port: int, timeout_s: float) -> bool:
    """Whether the vehicle's HEARTBEAT arrives on this UDP port within the timeout."""
    return any(m is not None and m.get_type() == "HEARTBEAT" for m in udp_messages(port, timeout_s))


def read_until(proc: subprocess.Popen, pattern: str, timeout_s: float) -> str:
    """Output up to the first line matching `pattern` (bounded); read from the pipe itself, so
    that nothing waits in a buffer while select() sees an empty pipe."""
    assert proc.stdout is not None
    fd = proc.stdout.fileno()
    text, deadline = "", time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if select.select([fd], [], [], 0.2)[0]:
            chunk = os.read(fd, 65536)
            if not chunk:
                break
            text += chunk.decode(errors="replace")
            if re.search(pattern, text, re.M):
                return text
    raise AssertionError(f"no line matching {pattern!r} within {timeout_s} s; output:\n{text}")


def pids_of(text: str) -> dict[str, int]:
    return {m.group(1).strip(): int(m.group(2)) for m in re.finditer(r"^  (\S.*?)\s+pid (\d+)$", text, re.M)}


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie is not alive
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] != "Z"
    except FileNotFoundError:
        return False


def ports_free(ports: StackPorts) -> bool:
    return all(port_free(p) for p in ports.tcp_ports()) and \
        all(port_free(p, kind=socket.SOCK_DGRAM) for p in ports.udp_ports())


def finish(proc: subprocess.Popen) -> str:
    """The rest of its output once it has exited by itself (bounded)."""
    try:
        out, _ = proc.communicate(timeout=20)
    except subprocess.TimeoutExpired as exc:
        raise AssertionError("octo-sim up did not stop within 20 s") from exc
    return out.decode(errors="replace")


def assert_all_gone(pids: dict[str, int], ports: StackPorts, timeout_s: float = 5.0) -> None:
    """Every child exits and every port is free again within timeout_s."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and (any(alive(p) for p in pids.values()) or not ports_free(ports)):
        time.sleep(0.1)
    assert not any(alive(p) for p in pids.values())
    assert ports_free(ports)


@pytest.mark.timeout(120)
def test_ctrl_c_stops_every_child_and_frees_every_port() -> None:
    """Once the vehicle is heard on its API port: every child and whatever they started go."""
    ports = StackPorts.for_instance(INSTANCE)
    assert ports_free(ports)
    with up("--no-bridge") as (proc, tag):
        text = read_until(proc, r"Ctrl-C stops everything", 60)
        pids = pids_of(text)
        assert set(pids) == {"octo-sitl", "octo-autopilot"}
        assert f"udpin://0.0.0.0:{ports.api_remote}" in text
        assert heard_on(ports.api_remote, 60), "no HEARTBEAT on the API port"
        proc.send_signal(signal.SIGINT)
        finish(proc)
        assert proc.returncode == 0
        assert_all_gone(pids, ports)
        assert tagged(tag) == []


@pytest.mark.timeout(120)
def test_a_killed_child_is_named_and_the_rest_are_stopped() -> None:
    ports = StackPorts.for_instance(INSTANCE)
    with up("--no-bridge") as (proc, tag):
        text = read_until(proc, r"Ctrl-C stops everything", 60)
        pids = pids_of(text)
        os.kill(pids["octo-sitl"], signal.SIGKILL)
        out = finish(proc)
        assert proc.returncode == 1
        assert re.search(r"error: octo-sitl exited", out), out
        assert_all_gone(pids, ports)
        assert tagged(tag) == []


def test_busy_port_is_refused_with_a_hint() -> None:
    ports = StackPorts.for_instance(INSTANCE)
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind(("127.0.0.1", ports.sim))
        s.listen()
        proc = subprocess.run([*OCTO_SIM, "up", "--instance", str(INSTANCE)],
                              capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert f"tcp {ports.sim}" in proc.stderr and "--instance" in proc.stderr
