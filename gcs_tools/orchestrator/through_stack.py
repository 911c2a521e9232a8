"""`octo-sim demo` through the whole stack, as a user would fly it.

`up` (octo-sitl, octo-autopilot, zenoh bridge, on ports picked free), then the GCS script
(`octo-gcs fly`) uploads the paper's mission over MAVLink, arms, flies it, lands and
disarms, while `octo-gcs record` records the telemetry from zenoh into the flight-core
time series. The artefacts are made from that recording. The autopilot's own 500 Hz time
series (`autopilot.csv`) and the plant's truth (`plant.csv`) are kept next to it.
"""
from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink

from gcs_tools.orchestrator.inprocess import RunConfig, RunResult
from gcs_tools.orchestrator.launcher import ChildFailed, ChildSpec, Stack
from gcs_tools.orchestrator.over_link import STATUS_TIME
from gcs_tools.orchestrator.stack import StackConfig, StackPorts, shared_lockstep_core, specs, zenoh_options
from gcs_tools.udp_listen import udp_messages
from octo_core.airframe import load_airframe
from octo_core.timeseries import read_csv

CIRCLE_PERIOD_S = 10.0
FLY_BOUND_S = 120.0  # wall seconds beyond the flight's own duration
READY_BOUND_S = 180.0  # wall seconds for the stack to become armable (cold numba cache, busy machine)


def wait_armable(stack: Stack, port: int, bound_s: float = READY_BOUND_S) -> float:
    """The stack's readiness handshake: block until the autopilot's SYS_STATUS, heard on the
    ground stations' UDP `port`, says its pre-arm checks pass (health bit
    MAV_SYS_STATUS_PREARM_CHECK, as MAVSDK's is_armable reads it), so the flight script starts
    on a vehicle that has compiled its kernels and holds a fresh state. ChildFailed if a child
    exits first or the bound passes. Returns the wall seconds it took."""
    start = time.monotonic()
    for msg in udp_messages(port, bound_s):
        stack.check()
        if (msg is not None and msg.get_type() == "SYS_STATUS"
                and msg.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK):
            return time.monotonic() - start
    raise stack.failure(stack.children[1], f"did not pass its pre-arm checks within {bound_s:g} s "
                                           "(no SYS_STATUS with the pre-arm bit)")


def mission_args(cfg: RunConfig) -> list[str]:
    """The paper mission for the case, lasting the run's duration."""
    duration = cfg.resolved_duration()
    if cfg.case == "circle":
        return ["circle", "--turns", repr(duration / CIRCLE_PERIOD_S)]
    return ["step", "--hold", repr(duration)]


def run_through_stack(cfg: RunConfig, out_dir: Path, progress: Callable[[float, float], None] | None = None,
                      realtime: bool = False) -> RunResult:
    """Fly `cfg.case` as a mission through the whole stack; timeseries.csv comes from zenoh."""
    airframe = load_airframe(cfg.airframe_path)
    duration = cfg.resolved_duration()
    out_dir.mkdir(parents=True, exist_ok=True)
    for stale in ("timeseries.csv", "metrics.json", "autopilot.csv", "plant.csv"):
        (out_dir / stale).unlink(missing_ok=True)
    stack_cfg = StackConfig(
        ports=StackPorts.free(), instance=0, airframe=cfg.airframe_path, profile=cfg.profile, seed=cfg.seed,
        mass_scale=cfg.mass_scale, gains=cfg.gains, adapt=cfg.adapt, epsilon=cfg.epsilon, realtime=realtime,
        speed=1.0 if realtime else math.inf,  # a demo flies as fast as it can
        zenoh_multicast=False, autopilot_log=str(out_dir / "autopilot.csv"), plant_log=str(out_dir / "plant.csv"),
        cpu=None if realtime else shared_lockstep_core())
    gcs = [sys.executable, "-m", "gcs_tools.gcs_cli"]
    common_zenoh = zenoh_options(stack_cfg)
    recorder = ChildSpec("octo-gcs record", [
        *gcs, "record", "--out", str(out_dir), "--case", cfg.case, "--profile", cfg.profile,
        "--duration", repr(duration), "--timeout", repr(duration * 20 + FLY_BOUND_S), *common_zenoh,
        *(["--airframe", cfg.airframe_path] if cfg.airframe_path else [])])

    # Progress: the plant's simulated time (its status lines) since the mission started.
    clock: dict[str, float | None] = {"sim": 0.0, "start": None}

    def on_sitl_line(line: str) -> None:
        m = STATUS_TIME.search(line)
        if m:
            clock["sim"] = sim = float(m.group(1))
            start = clock["start"]
            if progress is not None and start is not None:
                progress(max(0.0, min(sim - start, duration)), duration)

    def on_fly_line(line: str) -> None:
        if clock["start"] is None and "start" in line.lower():
            clock["start"] = clock["sim"]

    fly = ChildSpec("octo-gcs fly", [
        *gcs, "fly", *mission_args(cfg), "--connect", f"udpin:127.0.0.1:{stack_cfg.ports.api_remote}",
        "--timeout", repr(duration * 20 + FLY_BOUND_S)], on_line=on_fly_line)
    bound = duration * 20 + FLY_BOUND_S + 60.0
    stack = Stack(echo=None)
    try:
        children = specs(stack_cfg)
        children[0].argv = [*children[0].argv, "--status-interval", "1"]
        children[0].on_line = on_sitl_line
        for spec in children:
            stack.start(spec)
        wait_armable(stack, stack_cfg.ports.gcs_remote)  # nobody else listens there in a demo
        rec = stack.start(recorder)
        time.sleep(1.0)  # the recorder's zenoh session meets the bridge
        wall0 = time.perf_counter()
        pilot = stack.start(fly)
        # the recorder stops by itself at the end of the recorded span: that is fine
        stack.wait_exit(pilot, bound, "the flight", may_finish=(rec,))
        wall = time.perf_counter() - wall0
        if pilot.proc.returncode != 0:
            raise stack.failure(pilot, "did not complete the mission")
        rec_deadline = time.monotonic() + 30.0
        while rec.alive() and time.monotonic() < rec_deadline:
            time.sleep(0.1)
        if rec.alive():
            raise stack.failure(rec, "did not stop at the end of the recorded flight")
        if rec.proc.returncode != 0:
            raise stack.failure(rec, "failed")
    finally:
        stack.stop()
    ts = out_dir / "timeseries.csv"
    if not ts.exists():
        raise ChildFailed(f"octo-gcs record wrote no {ts}")
    columns = read_csv(ts)
    sim = float(columns["t"][-1] - columns["t"][0]) if len(columns["t"]) > 1 else 0.0
    if progress is not None:
        progress(duration, duration)
    return RunResult(config=cfg, columns=columns, sim_seconds=sim if math.isfinite(sim) else duration,
                     wall_seconds=wall, airframe=airframe)
