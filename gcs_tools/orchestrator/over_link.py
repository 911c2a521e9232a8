"""Fly a case through separate `octo-sitl` and `octo-autopilot` processes over MAVLink.

The same flight as `gcs_tools.orchestrator.inprocess`, but the plant and the controller are two OS
processes joined by the simulator link (lockstep by default). The autopilot writes the
time series from its own view (`timeseries.csv`), the plant its truth (`plant.csv`). A
process that dies, or a flight that takes longer than its bound, fails with a message
that names the process and quotes its last lines; both are always stopped.
"""
from __future__ import annotations

import re
import sys
import time
from collections.abc import Callable
from pathlib import Path

from gcs_tools.orchestrator.inprocess import RunConfig, RunResult
from gcs_tools.orchestrator.launcher import ChildFailed, ChildSpec, Stack, free_tcp_port
from gcs_tools.orchestrator.stack import LockstepPlacement, lockstep_placement
from octo_core.airframe import load_airframe
from octo_core.timeseries import read_csv

STATUS_TIME = re.compile(r"\bt=([0-9.]+) s\b")
FLEW = re.compile(r"flew ([0-9.]+) s at ([0-9.]+)x real time")
MIN_LOCKSTEP_RTF = 1.0  # a flight slower than real time in lockstep is a hang, not a flight
START_BOUND_S = 60.0    # process start, kernel loading, connection


def _cli(module: str) -> list[str]:
    return [sys.executable, "-m", module]


def run_over_link(cfg: RunConfig, out_dir: Path, progress: Callable[[float, float], None] | None = None,
                  realtime: bool = False, placement: LockstepPlacement | None = None) -> RunResult:
    """Fly `cfg` over the link; writes timeseries.csv and plant.csv into `out_dir`.

    In lockstep the processes run where `placement` says (default: `lockstep_placement()`);
    in real time wherever the OS puts them."""
    airframe = load_airframe(cfg.airframe_path)
    duration = cfg.resolved_duration()
    sensor_rate = cfg.control_rate_hz
    cfg.physics_steps_per_control()  # same divisibility rule as in-process
    out_dir.mkdir(parents=True, exist_ok=True)
    ts_path, plant_path = out_dir / "timeseries.csv", out_dir / "plant.csv"
    for stale in (ts_path, plant_path):
        stale.unlink(missing_ok=True)
    port = free_tcp_port()
    common = [*(["--airframe", cfg.airframe_path] if cfg.airframe_path else [])]
    if placement is None:
        placement = lockstep_placement()
    sitl_place, autopilot_place = ([], []) if realtime else (placement.sitl_args(), placement.autopilot_args())
    mode = ["--realtime"] if realtime else []

    def on_sitl_line(line: str) -> None:
        m = STATUS_TIME.search(line)
        if m and progress is not None:
            progress(min(float(m.group(1)), duration), duration)

    sitl = ChildSpec("octo-sitl", [
        *_cli("sitl.server"), "--listen", f"tcpin:127.0.0.1:{port}", "--profile", cfg.profile,
        "--seed", str(cfg.seed), "--mass-scale", repr(cfg.mass_scale), "--rate", repr(cfg.plant_rate_hz),
        "--sensor-rate", repr(sensor_rate), "--log", str(plant_path), "--status-interval", "1",
        *common, *sitl_place, *mode], ready_tcp_port=port, on_line=on_sitl_line)
    autopilot = ChildSpec("octo-autopilot", [
        *_cli("autopilot.main"), "--sim", f"tcp:127.0.0.1:{port}", "--demo", cfg.case,
        "--duration", repr(duration), "--rate", repr(cfg.control_rate_hz), "--gains", cfg.gains,
        *(["--no-adapt"] if not cfg.adapt else []),
        *(["--epsilon", repr(cfg.epsilon)] if cfg.epsilon is not None else []),
        "--log", str(ts_path), "--connect-timeout", "30", *common, *autopilot_place, *mode])

    bound = START_BOUND_S + duration / (1.0 if realtime else MIN_LOCKSTEP_RTF) * (1.5 if realtime else 1.0)
    stack = Stack(echo=None)
    try:
        stack.start(sitl)
        wall0 = time.perf_counter()
        ap = stack.start(autopilot)
        stack.wait_exit(ap, bound, f"the {duration:g} s flight")
        wall = time.perf_counter() - wall0
        if ap.proc.returncode != 0:
            raise stack.failure(ap, "failed")
    finally:
        stack.stop()
    # The autopilot times its own flight loop (from the first state to the last answer),
    # which leaves out process start-up and kernel loading; prefer it when it said so.
    for line in ap.tail:
        m = FLEW.search(line)
        if m and float(m.group(2)) > 0:
            wall = float(m.group(1)) / float(m.group(2))
    if not ts_path.exists():
        raise ChildFailed(f"octo-autopilot exited without writing {ts_path}")
    if progress is not None:
        progress(duration, duration)
    return RunResult(config=cfg, columns=read_csv(ts_path), sim_seconds=duration, wall_seconds=wall,
                     airframe=airframe)
