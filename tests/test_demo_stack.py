"""The README's main job: `octo-sim demo circle` through the whole stack, measured from zenoh."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from pymavlink import mavutil

from octo_core.timeseries import TIMESERIES_COLUMNS, read_csv


@pytest.mark.timeout(240)
def test_circle_mission_through_the_stack_meets_case2_from_the_zenoh_recording(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    proc = subprocess.run([sys.executable, "-m", "gcs_tools.orchestrator.sim_cli", "demo", "circle", "--duration", "25",
                           "--out", str(out)], capture_output=True, text=True, timeout=220)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "whole stack" in proc.stderr
    for name in ("timeseries.csv", "metrics.json", "autopilot.csv", "plant.csv", "path_3d.png", "tracking.png",
                 "errors.png", "thrusts.png"):
        assert (out / name).stat().st_size > 0, name
    cols = read_csv(out / "timeseries.csv")  # rebuilt from zenoh: state and reference
    assert list(cols)[:len(TIMESERIES_COLUMNS)] == list(TIMESERIES_COLUMNS)
    assert cols["t"][-1] >= 24.0 and len(cols["t"]) >= 24 * 40  # about 50 Hz over the flight
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["rms_position_error_m"] <= 1e-3
    assert metrics["max_yaw_error_rad"] <= 1e-3
    assert metrics["thrust_max_N"] <= metrics["thrust_limit_max_N"]
    assert "RMS position error from 15 s" in proc.stdout
    # the flight's MAVLink, as QGroundControl logs it, beside the recording
    log = mavutil.mavlink_connection(str(out / "flight.tlog"))
    kinds = set()
    while (msg := log.recv_match()) is not None:
        kinds.add(msg.get_type())
    log.close()
    assert {"HEARTBEAT", "LOCAL_POSITION_NED", "POSITION_TARGET_LOCAL_NED", "MISSION_CURRENT",
            "EXTENDED_SYS_STATE"} <= kinds and "BAD_DATA" not in kinds
