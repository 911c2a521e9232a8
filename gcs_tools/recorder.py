"""zenoh telemetry -> the flight-core time series (timeseries.csv) and metrics.json.

The autopilot stamps LOCAL_POSITION_NED, ATTITUDE, POSITION_TARGET_LOCAL_NED,
ACTUATOR_OUTPUT_STATUS and the ABSMC DEBUG_FLOAT_ARRAY of one control tick with the same
simulated time, so the recorder joins the position, attitude, reference, actuators and
controller topics on that time (to the millisecond) and writes one row per tick seen on
all of the first four; a row that lost one of them (zenoh DROP under congestion) is left
out and counted. Column by column (octo_core.timeseries has the contract):

- t: simulated time from the time origin (below); x..vz position, roll..r attitude;
  x_ref, y_ref, z_ref, yaw_ref the controller's reference; T1..T8 commanded thrusts,
  w1..w8 rotor speeds (ACTUATOR_OUTPUT_STATUS actuator[8..15], [16..23]).
- then, when the controller topic is there: roll_ref, pitch_ref (= roll + e_roll,
  pitch + e_pitch: the controller's error is reference minus estimate), u1..u8
  (actuator[0..7]), s_*, gamma_*, T_cmd, tau_roll, tau_pitch, tau_yaw; and landed (1 on
  the ground, from extended_state, held between its samples).

Beside it, `TlogWriter` keeps the vehicle's raw MAVLink (the bridge's `octo-mavlink/<sysid>`
records) as flight.tlog, the telemetry log QGroundControl and MAVProxy write, which
pymavlink's mavutil, mavlogdump.py and MAVExplorer open.

Time origin: ``reference`` (default) puts t = 0 at the first sample whose reference differs
from the first one recorded (the mission's first item taking over, to within one stream
period) and drops what came before, as the flight core's runs start at the trajectory's
start; ``first`` at the first complete row; ``none`` keeps the autopilot's time.
"""
from __future__ import annotations

import math
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gcs_tools import telemetry_schema as schema
from octo_core.timeseries import EXTRA_COLUMNS

REQUIRED_TOPICS = ("position", "attitude", "reference", "actuators")
TIME_ORIGINS = ("reference", "first", "none")
CHANNELS = schema.CONTROLLER_CHANNELS
REFERENCE_TOLERANCE = 1e-9
TLOG_NAME = "flight.tlog"
MOVING_REFERENCE_M_S = 0.01  # guess_case: the paper's circle moves x at up to 0.157 m/s


def _f(v: Any) -> float:
    return math.nan if v is None else float(v)


def _extract(topic: str, p: dict[str, Any]) -> tuple[float, ...] | None:
    """The numbers a row needs from one payload, in column order."""
    if topic == "position":
        return tuple(_f(p[k]) for k in ("x", "y", "z", "vx", "vy", "vz"))
    if topic == "attitude":
        return tuple(_f(p[k]) for k in ("roll", "pitch", "yaw", "p", "q", "r"))
    if topic == "reference":
        return tuple(_f(p[k]) for k in ("x", "y", "z", "yaw"))
    if topic == "actuators":
        return tuple(_f(v) for v in (*p["thrust_N"], *p["omega_rad_s"], *p["u"]))
    if topic == "controller":
        return tuple(_f(v) for v in (*p["s"], *p["gamma"], *p["error"], *p["wrench"]))
    return None


@dataclass
class RecordStats:
    """What a recording received and kept."""

    samples: dict[str, int] = field(default_factory=dict)
    rows: int = 0
    incomplete_rows: int = 0
    rejected: int = 0


class TelemetryRecorder:
    """Collects zenoh telemetry payloads of one vehicle and builds the time-series columns."""

    def __init__(self, sysid: int | None = None, *, time_origin: str = "reference",
                 duration_s: float | None = None, until_landed: bool = False) -> None:
        if time_origin not in TIME_ORIGINS:
            raise ValueError(f"time origin must be one of {TIME_ORIGINS}, got {time_origin!r}")
        self.sysid = sysid
        self.time_origin = time_origin
        self.duration_s = duration_s
        self.until_landed = until_landed
        self.done = threading.Event()
        self.stats = RecordStats()
        self._rows: dict[int, dict[str, tuple[float, ...]]] = {}
        self._wall: dict[int, float] = {}
        self._landed: list[tuple[float, float]] = []  # (t_sim_s, 1.0 on the ground else 0.0)
        self._first_ref: tuple[float, ...] | None = None
        self.origin_ms: int | None = None
        self._in_air_seen = False
        self._lock = threading.Lock()
        # Wall time between the first and last rows columns() kept (bridge receive times).
        self.wall_seconds = math.nan

    def add(self, payload: dict[str, Any]) -> None:
        """Take one decoded payload (any topic; others than this vehicle's are ignored)."""
        sysid = payload.get("sysid")
        if self.sysid is None:
            self.sysid = sysid
        if sysid != self.sysid:
            return
        topic = payload.get("topic")
        with self._lock:
            if not isinstance(topic, str):  # not one of the bridge's payloads
                self.stats.rejected += 1
                return
            self.stats.samples[topic] = self.stats.samples.get(topic, 0) + 1
            if topic == "status":
                self._status(payload)
                return
            if topic == "extended_state":
                t = payload.get("t_sim_s")  # None: heard before any stamped sample, so before them all
                self._landed.append((-math.inf if t is None else float(t),
                                     1.0 if payload["landed_state"] == 1 else 0.0))
                return
            try:
                values = _extract(topic, payload)
            except (KeyError, TypeError, ValueError):
                self.stats.rejected += 1
                return
            if values is None or payload.get("t_sim_s") is None:
                return
            ms = int(round(float(payload["t_sim_s"]) * 1000.0))
            self._rows.setdefault(ms, {})[topic] = values
            if topic == "position":
                self._wall[ms] = float(payload.get("t_wall_s") or math.nan)
                self._check_duration(ms)
            elif topic == "reference":
                self._track_origin(ms, values)

    def _status(self, payload: dict[str, Any]) -> None:
        landed = payload.get("landed_state")
        if landed in schema.IN_AIR_LANDED_STATES:
            self._in_air_seen = True
        elif landed == 1 and self._in_air_seen and self.until_landed:
            self.done.set()

    def _track_origin(self, ms: int, ref: tuple[float, ...]) -> None:
        if self._first_ref is None:
            self._first_ref = ref
            if self.time_origin != "reference":
                self.origin_ms = ms if self.time_origin == "first" else 0
            return
        if self.origin_ms is None and any(
                not (abs(a - b) <= REFERENCE_TOLERANCE) for a, b in zip(ref, self._first_ref)):
            self.origin_ms = ms

    def _check_duration(self, ms: int) -> None:
        """Done at the first tick past the window: by then the window's last tick has arrived whole."""
        if self.duration_s is not None and self.origin_ms is not None and \
                ms - self.origin_ms > self.duration_s * 1000.0:
            self.done.set()

    def columns(self) -> dict[str, np.ndarray]:
        """The time-series columns: TIMESERIES_COLUMNS, then the EXTRA_COLUMNS this stream carries."""
        with self._lock:
            rows = sorted(self._rows.items())
            wall = dict(self._wall)
            landed = sorted(self._landed)
            origin = self.origin_ms
        if not self.stats.samples:
            raise ValueError("nothing received: not one telemetry sample of any topic")
        if self.time_origin == "reference" and origin is None and not self.stats.samples.get("reference"):
            raise ValueError(f"no reference received, so no time origin (samples per topic: {self.stats.samples})")
        if self.time_origin == "reference" and origin is None:
            raise ValueError("the reference never changed during the recording: start recording before "
                             f"the mission starts, or use the time origin 'first' (samples per topic: "
                             f"{self.stats.samples})")
        complete = [(ms, r) for ms, r in rows if all(t in r for t in REQUIRED_TOPICS)]
        self.stats.incomplete_rows = len(rows) - len(complete)
        if self.time_origin == "first" and complete:
            origin = complete[0][0]
        t0 = origin or 0
        end = math.inf if self.duration_s is None else t0 + self.duration_s * 1000.0
        kept = [(ms, r) for ms, r in complete if t0 <= ms <= end]
        self.stats.rows = len(kept)
        if not kept:
            raise ValueError(f"no complete rows recorded (samples per topic: {self.stats.samples}); "
                             f"each row needs {', '.join(REQUIRED_TOPICS)} of the same time stamp")
        ms = np.array([k for k, _ in kept], dtype=float)
        pos = np.array([r["position"] for _, r in kept])
        att = np.array([r["attitude"] for _, r in kept])
        ref = np.array([r["reference"] for _, r in kept])
        act = np.array([r["actuators"] for _, r in kept])
        cols: dict[str, np.ndarray] = {"t": (ms - t0) * 1e-3}
        for j, name in enumerate(("x", "y", "z", "vx", "vy", "vz")):
            cols[name] = pos[:, j]
        for j, name in enumerate(("roll", "pitch", "yaw", "p", "q", "r")):
            cols[name] = att[:, j]
        for j, name in enumerate(("x_ref", "y_ref", "z_ref", "yaw_ref")):
            cols[name] = ref[:, j]
        for i in range(8):
            cols[f"T{i + 1}"] = act[:, i]
        for i in range(8):
            cols[f"w{i + 1}"] = act[:, 8 + i]
        extra: dict[str, np.ndarray] = {f"u{i + 1}": act[:, 16 + i] for i in range(8)}
        if any("controller" in r for _, r in kept):
            nan = (math.nan,) * 22
            ctl = np.array([r.get("controller", nan) for _, r in kept])
            extra["roll_ref"] = cols["roll"] + ctl[:, 12 + CHANNELS.index("roll")]
            extra["pitch_ref"] = cols["pitch"] + ctl[:, 12 + CHANNELS.index("pitch")]
            for j, ch in enumerate(CHANNELS):
                extra[f"s_{ch}"] = ctl[:, j]
                extra[f"gamma_{ch}"] = ctl[:, 6 + j]
            for j, name in enumerate(schema.WRENCH_NAMES):
                extra[name] = ctl[:, 18 + j]
        if landed:
            times = np.array([t for t, _ in landed]) * 1000.0
            values = np.array([v for _, v in landed])
            idx = np.searchsorted(times, ms, side="right") - 1
            extra["landed"] = np.where(idx >= 0, values[np.clip(idx, 0, None)], math.nan)
        cols.update({name: extra[name] for name in EXTRA_COLUMNS if name in extra})
        first, last = wall.get(int(ms[0]), math.nan), wall.get(int(ms[-1]), math.nan)
        self.wall_seconds = last - first if math.isfinite(first) and math.isfinite(last) else math.nan
        return cols

    def subscriber_callback(self, on_error: Callable[[str], None] = lambda _t: None) -> Callable[[Any], None]:
        """A zenoh subscriber callback feeding this recorder (payloads of another schema are counted and skipped)."""
        def callback(sample: Any) -> None:
            try:
                payload = schema.decode(sample.payload.to_bytes())
            except ValueError as exc:
                with self._lock:
                    self.stats.rejected += 1
                on_error(f"{sample.key_expr}: {exc}")
                return
            self.add(payload)
        return callback


class TlogWriter:
    """Appends one vehicle's raw MAVLink records (schema.raw_key) to a .tlog file, in arrival order."""

    def __init__(self, path: str | Path, recorder: TelemetryRecorder) -> None:
        self.path = Path(path)
        self.recorder = recorder  # whose vehicle: the one it records (any until it has heard one)
        self.messages = 0
        self._file = self.path.open("wb")
        self._lock = threading.Lock()

    def subscriber_callback(self) -> Callable[[Any], None]:
        """A zenoh subscriber callback for `octo-mavlink/<sysid>` samples."""
        def callback(sample: Any) -> None:
            sysid = str(sample.key_expr).rsplit("/", 1)[-1]
            if self.recorder.sysid is not None and sysid != str(self.recorder.sysid):
                return
            data = sample.payload.to_bytes()
            with self._lock:
                if not self._file.closed:
                    self._file.write(data)
                    self.messages += 1
        return callback

    def close(self) -> Path | None:
        """Close the log; returns its path, or None (and no file) when nothing came."""
        with self._lock:
            self._file.close()
        if self.messages == 0:
            self.path.unlink(missing_ok=True)
            return None
        return self.path


def guess_case(columns: dict[str, np.ndarray]) -> str:
    """'circle' when the x reference moves through most of the recording (a circle's does, but
    near its turning points), else 'step' (it moves once, for a few seconds at most). Judged on
    the whole recording: one that ends with a landing holds x still at its end."""
    t, x_ref = columns["t"], columns["x_ref"]
    if len(t) < 3:
        return "step"
    moving = np.abs(np.gradient(x_ref, t)) > MOVING_REFERENCE_M_S
    return "circle" if float(np.mean(moving)) > 0.5 else "step"
