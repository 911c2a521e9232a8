"""`octo-sim hil`: hardware-in-the-loop rehearsal of the simulator link over a serial line.

Locally it makes a virtual cable: two pseudo-terminals joined by `sitl.serial_line`, which
limits the byte rate to the baud rate and adds latency, jitter and frame loss; octo-sitl
opens one end, octo-autopilot the other, as they would open real UARTs, and both run in
real time. Before flying it checks the link budget (`sitl.link_budget`) and refuses rates
the line cannot carry, saying which rates fit. After the flight it reports the line's
statistics, the autopilot's loop timing and whether the case met its targets.

With real hardware the two ends are real devices on two machines: `octo-sim hil
--sitl-serial /dev/ttyUSB0:921600` runs only the plant on the PC's port (after the same
budget check), and the flight computer runs `octo-autopilot --sim serial:/dev/ttyAMA0:921600
--realtime ...` on its own.
"""
from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

from gcs_tools.launcher import ChildFailed, ChildSpec, Stack
from sitl.link_budget import ESC_RATE_HZ, GPS_RATE_HZ, max_fitting_rate, simulator_link
from sitl.serial_line import LineModel, SerialLineEmulator

PHYSICS_RATE_HZ = 1000.0
HIL_RMS_TARGET_M = {"circle": 0.005, "step": 0.005}
CANDIDATE_SENSOR_RATES = (500.0, 250.0, 200.0, 125.0, 100.0, 50.0, 40.0, 25.0, 20.0, 10.0)


class BudgetRefused(ValueError):
    """The chosen rates do not fit the line; the message says which do."""


@dataclass
class HilConfig:
    case: str = "circle"
    duration: float | None = None
    baud: int = 921600
    latency_s: float = 0.002
    jitter_s: float = 0.001
    loss: float = 0.01
    seed: int = 0
    sensor_rate_hz: float | None = None  # None: the fastest that fits the line
    control_rate_hz: float = 500.0
    profile: str = "ideal"
    gains: str = "default"
    max_lag_ms: float = 5.0
    sitl_serial: str | None = None  # DEVICE:BAUD of a real port: run the plant only

    def resolved_duration(self) -> float:
        return self.duration if self.duration is not None else {"step": 20.0, "circle": 40.0}[self.case]


def choose_sensor_rate(cfg: HilConfig) -> float:
    """The sensor rate to fly: the one asked for if it fits, else the fastest candidate that fits."""
    if cfg.sensor_rate_hz is not None:
        budget = simulator_link(cfg.baud, cfg.sensor_rate_hz, cfg.control_rate_hz)
        if not budget.fits:
            raise BudgetRefused(refusal(cfg.baud, budget.report()))
        return cfg.sensor_rate_hz
    for rate in CANDIDATE_SENSOR_RATES:
        if simulator_link(cfg.baud, rate, cfg.control_rate_hz).fits:
            return rate
    default = simulator_link(cfg.baud, cfg.control_rate_hz, cfg.control_rate_hz)
    raise BudgetRefused(refusal(cfg.baud, default.report()))


def refusal(baud: int, report: str) -> str:
    """Why the rates do not fit, and which would."""
    fits = []
    for esc, gps in ((ESC_RATE_HZ, GPS_RATE_HZ), (10.0, 5.0)):
        for msgs in (("ODOMETRY",), ("HIL_STATE_QUATERNION",)):
            r = max_fitting_rate(baud, msgs, gps_rate_hz=gps, esc_rate_hz=esc)
            fits.append(f"{msgs[0]} every sensor step at <= {r:.0f} Hz (and the autopilot answering each), "
                        f"with ESC_STATUS at {esc:g} Hz and HIL_GPS at {gps:g} Hz" if r >= 1 else
                        f"nothing with {msgs[0]}, ESC_STATUS at {esc:g} Hz and HIL_GPS at {gps:g} Hz")
    return (f"the simulator link's rates do not fit a {baud} baud line:\n{report}\nwhat fits:\n  "
            + "\n  ".join(fits))


def _module(name: str) -> list[str]:
    return [sys.executable, "-m", name]


def run_hil(cfg: HilConfig, out_dir: Path, out: TextIO = sys.stderr) -> dict:
    """Fly the case over an emulated serial line; returns the rehearsal report (also printed)."""
    from autopilot.airframe import load_airframe
    from gcs_tools.runs.metrics import compute_metrics
    from gcs_tools.runs.timeseries import read_csv

    sensor_rate = choose_sensor_rate(cfg)
    budget = simulator_link(cfg.baud, sensor_rate, cfg.control_rate_hz)
    out.write(budget.report() + "\n")
    duration = cfg.resolved_duration()
    out_dir.mkdir(parents=True, exist_ok=True)
    ts_path = out_dir / "timeseries.csv"
    ts_path.unlink(missing_ok=True)
    model = LineModel(baud=cfg.baud, latency_s=cfg.latency_s, jitter_s=cfg.jitter_s, loss=cfg.loss, seed=cfg.seed,
                      buffer_bytes=4096)
    with SerialLineEmulator(model) as line, Stack(echo=out) as stack:
        out.write(f"serial line: {line.end_a} (octo-sitl) <-> {line.end_b} (octo-autopilot), {cfg.baud} baud, "
                  f"latency {cfg.latency_s * 1e3:g} ms, jitter {cfg.jitter_s * 1e3:g} ms, loss {cfg.loss:.1%}\n")
        stack.start(ChildSpec("octo-sitl", [
            *_module("sitl.server"), "--listen", f"serial:{line.end_a}:{cfg.baud}", "--realtime",
            "--sensor-rate", repr(sensor_rate), "--rate", repr(PHYSICS_RATE_HZ), "--profile", cfg.profile,
            "--seed", str(cfg.seed), "--status-interval", "5", "--max-lag-ms", repr(cfg.max_lag_ms)]))
        time.sleep(0.5)
        ap = stack.start(ChildSpec("octo-autopilot", [
            *_module("autopilot.main"), "--sim", f"serial:{line.end_b}:{cfg.baud}", "--realtime",
            "--demo", cfg.case, "--duration", repr(duration), "--rate", repr(cfg.control_rate_hz),
            "--gains", cfg.gains, "--log", str(ts_path), "--connect-timeout", "20"]))
        deadline = time.monotonic() + duration * 1.5 + 60.0
        while ap.alive():
            dead = stack.wait_any(timeout_s=0.2)
            if dead is not None and dead is not ap:
                raise stack.failure(dead, "exited during the rehearsal")
            if time.monotonic() > deadline:
                raise ChildFailed("octo-autopilot did not finish the rehearsal in time; its last lines:\n"
                                  + "\n".join(f"    {x}" for x in ap.tail))
        if ap.proc.returncode != 0:
            raise stack.failure(ap, "failed")
        loop_line = next((x for x in reversed(ap.tail) if "loop:" in x), "")
    airframe = load_airframe()
    metrics = compute_metrics(read_csv(ts_path), case=cfg.case, profile=cfg.profile, wall_seconds=duration,
                              thrust_min_N=airframe.thrust_min_N, thrust_max_N=airframe.thrust_max_N)
    rms = metrics["rms_position_error_m"]
    target = HIL_RMS_TARGET_M[cfg.case]
    report = {
        "baud": cfg.baud, "latency_s": cfg.latency_s, "jitter_s": cfg.jitter_s, "loss": cfg.loss,
        "sensor_rate_hz": sensor_rate, "control_rate_hz": cfg.control_rate_hz,
        "budget_utilisation": [budget.utilisation(d) for d in budget.directions],
        "line": {name: d.stats.as_dict()
                 for name, d in (("plant_to_autopilot", line.a_to_b), ("autopilot_to_plant", line.b_to_a))},
        "loop": loop_line.split("loop:", 1)[-1].strip(),
        "rms_position_error_m": rms, "rms_target_m": target,
        "meets_target": rms is not None and rms <= target,
        "metrics": metrics,
    }
    down, up = line.a_to_b.stats, line.b_to_a.stats
    out.write(
        f"rehearsal: plant->autopilot {down.frames} frames, {down.frames_lost} lost, delay mean "
        f"{down.mean_delay_s * 1e3:.2f} ms max {down.max_delay_s * 1e3:.2f} ms; autopilot->plant {up.frames} frames, "
        f"{up.frames_lost} lost, delay mean {up.mean_delay_s * 1e3:.2f} ms max {up.max_delay_s * 1e3:.2f} ms\n"
        f"rehearsal: {report['loop']}\n"
        f"rehearsal: RMS position error {rms * 1e3 if rms is not None else float('nan'):.2f} mm "
        f"(target <= {target * 1e3:g} mm): {'MEETS' if report['meets_target'] else 'MISSES'} the target\n")
    return report


def run_sitl_on_device(cfg: HilConfig, out: TextIO = sys.stderr) -> int:
    """Real hardware: the plant alone, in real time, on a real serial port, after the budget check."""
    device, _, baud_text = cfg.sitl_serial.rpartition(":")
    if not device or not baud_text.isdigit():
        raise ValueError(f"--sitl-serial must be DEVICE:BAUD, got {cfg.sitl_serial!r}")
    cfg.baud = int(baud_text)
    sensor_rate = choose_sensor_rate(cfg)
    out.write(simulator_link(cfg.baud, sensor_rate, cfg.control_rate_hz).report() + "\n")
    out.write(f"on the flight computer: octo-autopilot --sim serial:<its device>:{cfg.baud} --realtime "
              f"--demo {cfg.case} (or with its GCS link)\n")
    with Stack(echo=out) as stack:
        stack.start(ChildSpec("octo-sitl", [
            *_module("sitl.server"), "--listen", f"serial:{device}:{cfg.baud}", "--realtime",
            "--sensor-rate", repr(sensor_rate), "--profile", cfg.profile, "--seed", str(cfg.seed)]))
        try:
            dead = stack.wait_any()
        except KeyboardInterrupt:
            return 0
        raise stack.failure(dead, "exited")
