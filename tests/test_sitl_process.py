"""octo-sitl as a process: lockstep really waits, bad input is survived, reconnects, signals.

Every process is started on a free port (the server binds port 0 and names the port on its
first stdout line), every wait is bounded, and every process is killed in a finally.
"""
from __future__ import annotations

import math
import os
import re
import select
import signal
import socket
import struct
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from autopilot.sim_link import actuator_controls
from octo_core.byte_links import ByteLink, TcpClientLink, UdpLink
from octo_core.sim_link_messages import encode, new_codec
from octo_core.transport import MavlinkPort
from processes import stop

WAIT_S = 90.0  # a bound: the plant compiles (or loads) its kernels before it listens


@contextmanager
def running(argv: list[str], stderr_path: Path) -> Iterator[tuple[subprocess.Popen, str]]:
    """Start a process whose first stdout line names where it listens; stop it afterwards."""
    with stderr_path.open("w") as err:
        proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=err, text=True, cwd=stderr_path.parent)
    try:
        ready, _, _ = select.select([proc.stdout], [], [], WAIT_S)
        assert ready, f"{argv[2]} did not start within {WAIT_S} s: {stderr_path.read_text()}"
        line = proc.stdout.readline()
        assert "listening on" in line, line + stderr_path.read_text()
        yield proc, line.split("listening on ")[1].split()[0]
    finally:
        stop(proc)


def sitl_argv(*args: str) -> list[str]:
    return [sys.executable, "-m", "sitl.server", "--listen", "127.0.0.1:0", "--status-interval", "60", *args]


def port_of(where: str) -> int:
    return int(where.rsplit(":", 1)[1])


class MasterLink(ByteLink):
    """The master side of a pty pair, as the far end of a serial cable."""

    def __init__(self, fd: int) -> None:
        self.fd = fd
        os.set_blocking(fd, False)

    def filenos(self) -> list[int]:
        return [self.fd]

    def read(self) -> bytes:
        try:
            return os.read(self.fd, 65536)
        except BlockingIOError:
            return b""

    def write(self, data: bytes) -> bool:
        os.write(self.fd, data)
        return True

    @property
    def connected(self) -> bool:
        return True

    def close(self) -> None:
        pass  # the test closes the pty


class FakeAutopilot:
    """A scripted autopilot on the simulator link."""

    def __init__(self, port: int | None = None, link=None) -> None:
        if link is None:
            link = TcpClientLink("127.0.0.1", port)
            assert link.connect(timeout_s=WAIT_S)
        self.port = MavlinkPort(link, 1, 1)
        self.pending: list[mavlink.MAVLink_message] = []

    def send(self, *msgs: mavlink.MAVLink_message) -> None:
        self.port.send(*msgs)

    def heartbeat(self) -> None:
        self.send(mavlink.MAVLink_heartbeat_message(14, 0, 0, 0, 3, 3))

    def collect(self, seconds: float) -> list[mavlink.MAVLink_message]:
        end, out = time.monotonic() + seconds, self.pending
        self.pending = []
        while time.monotonic() < end:
            out += self.port.receive(max(0.0, min(0.05, end - time.monotonic())))
        return out

    def wait_for(self, pred: Callable[[mavlink.MAVLink_message], bool], timeout: float = WAIT_S):
        """The first message that satisfies pred; those after it in the same read are kept."""
        end = time.monotonic() + timeout
        while True:
            while self.pending:
                m = self.pending.pop(0)
                if pred(m):
                    return m
            if time.monotonic() >= end:
                raise AssertionError("expected message did not arrive")
            self.pending = self.port.receive(0.05)

    def next_state(self, timeout: float = WAIT_S):
        return self.wait_for(lambda m: m.get_type() == "ODOMETRY", timeout)

    def answer(self, time_usec: int, u: float | list[float] = 0.5) -> None:
        msg = actuator_controls(time_usec, np.zeros(8), armed=True, lockstep=True)
        msg.controls = (list(u) if isinstance(u, list) else [u] * 8) + [0.0] * 8
        self.send(msg)

    def close(self) -> None:
        self.port.close()


def test_streams_after_the_heartbeat_and_waits_for_each_answer(tmp_path):
    with running(sitl_argv("--resend-timeout", "10"), tmp_path / "sitl.err") as (proc, where):
        ap = FakeAutopilot(port_of(where))
        try:
            before = ap.collect(0.4)
            assert {m.get_type() for m in before} <= {"HEARTBEAT"}  # nothing streams before our HEARTBEAT
            ap.heartbeat()
            first = ap.next_state()
            assert first.time_usec == 0
            assert not [m for m in ap.collect(0.4) if m.get_type() == "ODOMETRY"]  # lockstep: it waits
            ap.answer(0)
            assert ap.next_state().time_usec == 2000
        finally:
            ap.close()


def test_a_slow_autopilot_slows_the_plant_and_no_step_is_lost(tmp_path):
    with running(sitl_argv(), tmp_path / "sitl.err") as (proc, where):
        ap = FakeAutopilot(port_of(where))
        try:
            ap.heartbeat()
            times, t0 = [], time.monotonic()
            for _ in range(15):
                st = ap.next_state()
                times.append(st.time_usec)
                time.sleep(0.02)
                ap.answer(st.time_usec)
            wall = time.monotonic() - t0
            assert times == [2000 * k for k in range(15)]
            assert wall >= 15 * 0.02  # the plant went at the autopilot's pace: 20 ms per 2 ms step
        finally:
            ap.close()


def test_an_unanswered_step_is_resent_unchanged(tmp_path):
    with running(sitl_argv("--resend-timeout", "0.2"), tmp_path / "sitl.err") as (proc, where):
        ap = FakeAutopilot(port_of(where))
        try:
            ap.heartbeat()
            first = ap.next_state()
            again = ap.next_state(timeout=3.0)
            assert again.time_usec == first.time_usec and again.get_payload() == first.get_payload()
        finally:
            ap.close()


def test_garbage_and_bad_controls_are_counted_and_never_reach_the_dynamics(tmp_path):
    log = tmp_path / "plant.csv"
    with running(sitl_argv("--log", str(log)), tmp_path / "sitl.err") as (proc, where):
        ap = FakeAutopilot(port_of(where))
        try:
            ap.heartbeat()
            tx = new_codec(1, 1)
            corrupt = bytearray(encode(tx, mavlink.MAVLink_heartbeat_message(14, 0, 0, 0, 3, 3)))
            corrupt[-2] ^= 0x55
            body = struct.pack("<BBBBBBBHB", 0xFD, 1, 0, 0, 0, 1, 1, 0xBEEF, 0x0F) + b"\x07"
            unknown = body + struct.pack("<H", mavlink.x25crc(body[1:]).crc)
            ap.port.link.write(b"\x00garbage\xff" + bytes(corrupt) + unknown)
            plans = [[math.nan] * 8, [1.5] * 8, [math.inf] + [0.5] * 7] + [0.5] * 5
            for u in plans:
                st = ap.next_state()
                ap.answer(st.time_usec, u)
            ap.next_state()
        finally:
            ap.close()
        assert stop(proc) == 0
    status = (tmp_path / "sitl.err").read_text().strip().splitlines()[-1]
    assert "stopped;" in status
    assert "garbage=9B" in status and "bad_crc=1" in status and "unknown=1" in status and "rejected=3" in status
    data = np.genfromtxt(log, delimiter=",", names=True)
    u = np.column_stack([data[f"u{i}"] for i in range(1, 9)])
    assert np.all(np.isfinite(u)) and np.all((u >= 0) & (u <= 1))
    np.testing.assert_array_equal(u[:3], 0.0)  # rejected before any good command: motors stay at zero
    np.testing.assert_array_equal(u[3:8], 0.5)


def test_survives_a_disconnect_and_serves_the_next_autopilot(tmp_path):
    with running(sitl_argv(), tmp_path / "sitl.err") as (proc, where):
        ap = FakeAutopilot(port_of(where))
        ap.heartbeat()
        for _ in range(3):
            ap.answer(ap.next_state().time_usec)
        ap.close()  # step 3 (6000 us) pending
        ap = FakeAutopilot(port_of(where))
        try:
            ap.heartbeat()
            st = ap.next_state()
            assert st.time_usec == 6000 and st.reset_counter == 0
        finally:
            ap.close()
        assert proc.poll() is None


def test_reset_on_connect_starts_the_next_flight_on_the_ground(tmp_path):
    with running(sitl_argv("--reset-on-connect"), tmp_path / "sitl.err") as (proc, where):
        ap = FakeAutopilot(port_of(where))
        ap.heartbeat()
        for _ in range(20):
            ap.answer(ap.next_state().time_usec, 1.0)
        ap.close()
        ap = FakeAutopilot(port_of(where))
        try:
            ap.heartbeat()
            st = ap.next_state()
            assert (st.time_usec, st.reset_counter, st.z) == (0, 1, 0.0)
        finally:
            ap.close()


def test_realtime_paces_by_the_wall_clock_and_holds_the_command(tmp_path):
    """Simulated time advances with the wall clock without answers. The wall span is taken
    from the first state to the end of a drain of the socket, so a reader that fell behind
    does not count against the plant, and time the plant's status line says slipped (this
    machine stalled it for longer than --max-lag-ms) is added back."""
    err = tmp_path / "sitl.err"
    with running(sitl_argv("--realtime"), err) as (proc, where):
        ap = FakeAutopilot(port_of(where))
        try:
            ap.heartbeat()
            ap.next_state()
            wall_start = time.monotonic()
            msgs = ap.collect(1.5)
            while batch := ap.port.receive(0.0):  # drain what this reader has not read yet
                msgs += batch
            wall_span = time.monotonic() - wall_start
        finally:
            ap.close()
    states = [m for m in msgs if m.get_type() == "ODOMETRY"]
    sim_span = (states[-1].time_usec - states[0].time_usec) / 1e6
    slipped_s = float(re.findall(r"slipped=([0-9.]+)s", err.read_text())[-1])
    assert sim_span < wall_span + 0.01  # never ahead of the wall clock
    assert sim_span + slipped_s > 0.9 * wall_span - 0.02, (sim_span, slipped_s, wall_span)
    steps = np.diff([m.time_usec for m in states])
    assert np.all(steps > 0) and np.all(steps % 2000 == 0)  # sensor steps, in order
    assert np.mean(steps == 2000) > 0.8  # nearly all sent (a machine stall is caught up on)


def test_realtime_catch_up_sends_only_the_newest_state(tmp_path):
    """Stop the plant process for 60 ms: it catches up on the gap, sends the newest ODOMETRY
    of it (not the 30 stale ones that would queue on a serial line) and every HIL_GPS."""
    err = tmp_path / "sitl.err"
    # --max-lag-ms 1000: however long this machine stretches the stop, it is caught up, not slipped
    with running(sitl_argv("--realtime", "--max-lag-ms", "1000"), err) as (proc, where):
        ap = FakeAutopilot(port_of(where))
        try:
            ap.heartbeat()
            ap.next_state()
            before = ap.collect(0.3)
            os.kill(proc.pid, signal.SIGSTOP)
            time.sleep(0.06)
            os.kill(proc.pid, signal.SIGCONT)
            msgs = before + ap.collect(0.5)
        finally:
            ap.close()
    odometry = np.array([m.time_usec for m in msgs if m.get_type() == "ODOMETRY"])
    gps = np.array([m.time_usec for m in msgs if m.get_type() == "HIL_GPS"])
    steps = np.diff(odometry)
    assert np.all(steps > 0) and np.all(steps % 2000 == 0)
    skipped = steps[steps > 2000]  # the gap, caught up in passes of 20 steps (it reads the link between)
    assert skipped.sum() >= 40_000 and skipped.max() <= 20_000, steps
    assert len(gps) >= 6 and np.all(np.diff(gps) == 100_000)  # HIL_GPS: none superseded
    superseded = [int(x) for x in re.findall(r"superseded=([0-9]+)", err.read_text())]
    assert superseded and superseded[-1] >= (skipped // 2000 - 1).sum(), err.read_text()


def _one_exchange(ap: FakeAutopilot) -> None:
    """HEARTBEAT, the first state, its answer, and the next state one step on."""
    try:
        ap.heartbeat()
        ap.answer(ap.next_state().time_usec)
        assert ap.next_state().time_usec == 2000
    finally:
        ap.close()


def test_udp_and_serial_links(tmp_path):
    with running(sitl_argv("--listen", "udpin:127.0.0.1:0"), tmp_path / "udp.err") as (proc, where):
        _one_exchange(FakeAutopilot(link=UdpLink("127.0.0.1", port_of(where), bind=False)))
    master, slave = os.openpty()
    try:
        tty = os.ttyname(slave)
        with running(sitl_argv("--listen", f"serial:{tty}:921600"), tmp_path / "serial.err") as (proc, where):
            _one_exchange(FakeAutopilot(link=MasterLink(master)))  # the pty's other end stands in for the cable
    finally:
        os.close(master)
        os.close(slave)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signals_stop_it_cleanly(tmp_path, sig):
    with running(sitl_argv(), tmp_path / "sitl.err") as (proc, where):
        assert stop(proc, sig) == 0
    assert "stopped;" in (tmp_path / "sitl.err").read_text()


@pytest.mark.parametrize("args", [["--rate", "1000", "--sensor-rate", "300"], ["--listen", "tcpin:nowhere"],
                                  ["--speed", "-1"], ["--home", "1,2"], ["--airframe", "/nonexistent.toml"],
                                  ["--seed", "-1"], ["--log", "/nonexistent/dir/plant.csv"]])
def test_bad_options_exit_with_2(args):
    argv = [sys.executable, "-m", "sitl.server", *args]
    done = subprocess.run(argv, capture_output=True, text=True, timeout=WAIT_S)
    assert done.returncode == 2 and "error" in done.stderr


def test_listen_on_tcp_colon_is_refused_with_the_listening_form():
    """tcp: names a client: octo-sitl refuses it, naming tcpin:, and connects nowhere."""
    with socket.socket() as server:  # where a tcp: client would connect
        server.bind(("127.0.0.1", 0))
        server.listen()
        where = f"127.0.0.1:{server.getsockname()[1]}"
        done = subprocess.run([sys.executable, "-m", "sitl.server", "--listen", f"tcp:{where}"],
                              capture_output=True, text=True, timeout=WAIT_S)
        assert done.returncode == 2 and "listening" not in done.stdout
        assert f"give tcpin:{where} to serve on TCP" in done.stderr, done.stderr
        assert select.select([server], [], [], 0)[0] == []  # no connection came in
