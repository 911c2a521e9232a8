"""Lockstep at a speed factor: the pacer's arithmetic, octo-sitl paced by it, and the short status line."""
from __future__ import annotations

import math
import subprocess
import sys
import time

import pytest

from sitl.pacing import LockstepPacer, format_speed, parse_speed
from test_sitl_process import FakeAutopilot, port_of, running, sitl_argv


def test_speed_spellings() -> None:
    assert parse_speed("max") == math.inf and parse_speed(" MAX ") == math.inf
    assert parse_speed("2.5") == 2.5
    for bad in ("0", "-1", "nan", "inf", "fast", ""):
        with pytest.raises(ValueError, match="number > 0 or 'max'"):
            parse_speed(bad)
    assert format_speed(math.inf) == "max" and parse_speed(format_speed(0.5)) == 0.5


def test_unpaced_sends_at_once() -> None:
    p = LockstepPacer()
    assert not p.paced
    assert p.due(100.0, now=5.0) == 5.0


def test_paced_from_one_origin_without_drift() -> None:
    p = LockstepPacer(speed=2.0, max_lag_s=0.1)
    assert p.due(10.0, now=100.0) == 100.0  # the first state sets the origin
    assert p.due(10.002, now=100.0) == pytest.approx(100.001)  # 2 ms of flight in 1 ms of wall
    # each answer late by a jitter does not push the schedule: due times stay on the origin's grid
    assert p.due(10.004, now=100.0015) == pytest.approx(100.002)
    assert p.due(11.0, now=100.0) == pytest.approx(100.5)
    assert p.slips == 0


def test_a_stall_slips_instead_of_bursting() -> None:
    p = LockstepPacer(speed=1.0, max_lag_s=0.1)
    p.due(0.0, now=0.0)
    assert p.due(0.05, now=0.09) == 0.09  # 40 ms behind: within the lag, sent now, caught up on
    assert p.due(0.1, now=1.1) == 1.1  # 1 s behind (a stall): slipped, the origin moves
    assert p.slips == 1 and p.slipped_s == pytest.approx(1.0)
    assert p.due(0.2, now=1.1) == pytest.approx(1.2)  # paced again from the new origin


def test_restart_and_time_going_back_set_a_new_origin() -> None:
    p = LockstepPacer(speed=1.0)
    p.due(5.0, now=0.0)
    p.restart()
    assert p.due(9.0, now=50.0) == 50.0
    assert p.due(0.0, now=51.0) == 51.0  # a plant reset to t = 0
    assert p.due(0.5, now=51.0) == pytest.approx(51.5)


def test_octo_sitl_lockstep_paced_at_its_speed(tmp_path) -> None:
    """With --speed 0.5 a fake autopilot answering at once gets no more than 0.5 simulated seconds per
    wall second (unpaced, this exchange runs several times real time); the load of the machine can only slow it."""
    err = tmp_path / "sitl.err"
    with running(sitl_argv("--speed", "0.5", "--status-interval", "0.5"), err) as (proc, where):
        ap = FakeAutopilot(port_of(where))
        try:
            ap.heartbeat()
            first = ap.next_state()
            wall0 = time.monotonic()
            t = first.time_usec
            while time.monotonic() - wall0 < 1.0:
                ap.answer(t)
                t = ap.next_state().time_usec
            wall = time.monotonic() - wall0
        finally:
            ap.close()
    sim = (t - first.time_usec) / 1e6
    assert 0 < sim <= 0.5 * wall + 0.004, (sim, wall)
    lines = err.read_text().splitlines()
    short = [line for line in lines if " rtf=" in line and "stopped;" not in line]
    assert short and all("in=" not in line and len(line) < 120 for line in short)  # short, not every counter
    assert "stopped;" in lines[-1] and " in=" in lines[-1]  # every counter on exit


def test_octo_sitl_rejects_speed_max_in_real_time() -> None:
    r = subprocess.run([sys.executable, "-m", "sitl.server", "--realtime", "--speed", "max"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "--speed max needs lockstep" in r.stderr
