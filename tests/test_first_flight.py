"""The first flight a new user makes, the README's main job: `octo-sim demo circle` through the
whole stack, measured from zenoh, with an empty numba cache (every kernel compiled in the run)
while two other processes keep both cores busy.

It must pass every time: the plant and the autopilot compile before they declare themselves
ready, the demo starts the flight script only once the autopilot reports its pre-arm checks
passing, and the script retries an arm refused for a transient reason. The busy loops run until
the mission starts, which is where those races are; the flight itself goes at the machine's
pace. One such flight serves the module: one test looks at the cold start, the other at the
artefacts (the recording from zenoh, the metrics, the figures, the MAVLink log).
benchmarks/first_flight.py runs it ten times from a fresh clone, busy throughout.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
from pymavlink import mavutil

from octo_core.timeseries import TIMESERIES_COLUMNS, read_csv

OCTO_SIM = [sys.executable, "-m", "gcs_tools.orchestrator.sim_cli"]  # octo-sim, from this interpreter

BUSY = "while True: pass"
BOUND_S = 900.0  # cold compile of every kernel at a third of a core, then the flight
DURATION_S = 25.0  # the RMS window (from 15 s) spans a whole period of the circle
FLYING = "  sim "  # the demo's progress line, printed from the mission's start on
pytestmark = pytest.mark.timeout(BOUND_S + 60)


@pytest.fixture(scope="module")
def first_flight(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Path, subprocess.CompletedProcess]]:
    """(run directory, the finished `octo-sim demo circle`) of a cold-cache demo on a machine kept
    busy until the mission starts (its first progress line: compiled, ready, armed, flying)."""
    tmp = tmp_path_factory.mktemp("first-flight")
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp / "numba-cache"))
    out = tmp / "run"
    argv = [*OCTO_SIM, "demo", "circle", "--duration", repr(DURATION_S), "--out", str(out)]
    hogs = [subprocess.Popen([sys.executable, "-c", BUSY]) for _ in range(2)]
    try:
        proc = subprocess.Popen(argv, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        assert proc.stderr is not None
        head = []
        for line in proc.stderr:  # until the mission starts (or the demo ends)
            head.append(line)
            if line.startswith(FLYING):
                break
    finally:
        for hog in hogs:
            hog.kill()
            hog.wait(timeout=10)
    try:
        stdout, rest = proc.communicate(timeout=BOUND_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    yield out, subprocess.CompletedProcess(argv, proc.returncode, stdout, "".join(head) + rest)


def test_cold_cache_whole_stack_demo_on_a_busy_machine(first_flight) -> None:
    out, r = first_flight
    assert r.returncode == 0, r.stdout + r.stderr
    assert "whole stack" in r.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["rms_position_error_m"] < 1e-3  # it flew the circle (RMS from 15 s), not just ended
    assert any((out.parent / "numba-cache").rglob("*.nbi"))  # the kernels really were compiled in this run


def test_circle_mission_through_the_stack_meets_case2_from_the_zenoh_recording(first_flight) -> None:
    out, r = first_flight
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    for name in ("timeseries.csv", "metrics.json", "autopilot.csv", "plant.csv", "path_3d.png", "tracking.png",
                 "errors.png", "thrusts.png"):
        assert (out / name).stat().st_size > 0, name
    cols = read_csv(out / "timeseries.csv")  # rebuilt from zenoh: state and reference
    assert list(cols)[:len(TIMESERIES_COLUMNS)] == list(TIMESERIES_COLUMNS)
    assert cols["t"][-1] >= DURATION_S - 1 and len(cols["t"]) >= (DURATION_S - 1) * 40  # about 50 Hz over the flight
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["rms_position_error_m"] <= 1e-3
    assert metrics["max_yaw_error_rad"] <= 1e-3
    assert metrics["thrust_max_N"] <= metrics["thrust_limit_max_N"]
    assert "RMS position error from 15 s" in r.stdout
    # the flight's MAVLink, as QGroundControl logs it, beside the recording
    log = mavutil.mavlink_connection(str(out / "flight.tlog"))
    kinds = set()
    while (msg := log.recv_match()) is not None:
        kinds.add(msg.get_type())
    log.close()
    assert {"HEARTBEAT", "LOCAL_POSITION_NED", "POSITION_TARGET_LOCAL_NED", "MISSION_CURRENT",
            "EXTENDED_SYS_STATE"} <= kinds and "BAD_DATA" not in kinds
