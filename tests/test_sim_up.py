"""`octo-sim up`: everything starts, Ctrl-C leaves no process and no bound port, a dead child is named."""
from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import time

import pytest

from gcs_tools.orchestrator.launcher import port_free
from octo_core.ports import StackPorts

OCTO_SIM = [sys.executable, "-m", "gcs_tools.orchestrator.sim_cli"]  # octo-sim, from this interpreter

INSTANCE = 37  # away from a stack a developer may have up on the default ports


def start_up(*extra: str) -> subprocess.Popen:
    return subprocess.Popen([*OCTO_SIM, "up", "--instance", str(INSTANCE), *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)


def read_until(proc: subprocess.Popen, pattern: str, timeout_s: float) -> str:
    """Output up to the first line matching `pattern` (bounded)."""
    import selectors
    sel = selectors.DefaultSelector()
    sel.register(proc.stdout, selectors.EVENT_READ)
    text, deadline = "", time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if sel.select(timeout=0.2):
            line = proc.stdout.readline()
            if not line:
                break
            text += line
            if re.search(pattern, line):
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
    try:
        out, _ = proc.communicate(timeout=20)
    except subprocess.TimeoutExpired as exc:
        os.killpg(proc.pid, signal.SIGKILL)
        out, _ = proc.communicate()
        raise AssertionError("octo-sim up did not stop within 20 s") from exc
    return out


@pytest.mark.timeout(120)
def assert_all_gone(pids: dict[str, int], ports: StackPorts, timeout_s: float = 5.0) -> None:
    """Every child exits and every port is free again within timeout_s."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and (any(alive(p) for p in pids.values()) or not ports_free(ports)):
        time.sleep(0.1)
    assert not any(alive(p) for p in pids.values())
    assert ports_free(ports)


def test_ctrl_c_stops_every_child_and_frees_every_port() -> None:
    ports = StackPorts.for_instance(INSTANCE)
    assert ports_free(ports)
    proc = start_up("--no-bridge")
    try:
        text = read_until(proc, r"Ctrl-C stops everything", 60)
        pids = pids_of(text)
        assert set(pids) == {"octo-sitl", "octo-autopilot"}
        assert f"udpin://0.0.0.0:{ports.api_remote}" in text
        time.sleep(1.0)
        proc.send_signal(signal.SIGINT)
        finish(proc)
        assert proc.returncode == 0
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert_all_gone(pids, ports)


@pytest.mark.timeout(120)
def test_a_killed_child_is_named_and_the_rest_are_stopped() -> None:
    ports = StackPorts.for_instance(INSTANCE)
    proc = start_up("--no-bridge")
    try:
        text = read_until(proc, r"Ctrl-C stops everything", 60)
        pids = pids_of(text)
        os.kill(pids["octo-sitl"], signal.SIGKILL)
        out = finish(proc)
        assert proc.returncode == 1
        assert re.search(r"error: octo-sitl exited", out), out
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert_all_gone(pids, ports)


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
