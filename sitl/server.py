"""`octo-sitl`: the plant behind the simulator end of a PX4-style simulator MAVLink link.

A thin module around `sitl.plant.Plant` (all physics lives there). It serves one autopilot
at a time (TCP server on 127.0.0.1:4560 by default; UDP or a serial port instead) and, as
PX4's simulators do, starts streaming only after the autopilot's first HEARTBEAT.

The exchange (lockstep, the default). The plant steps at `--rate` (1 kHz), the link at
`--sensor-rate` (500 Hz, the controller's rate), so one exchange covers
n = rate / sensor_rate physics steps. For exchange k, with time_usec = k * 1e6 / sensor_rate
(an exact integer):

    plant -> autopilot   state at t_k: [ESC_STATUS x2], [EXTENDED_SYS_STATE], HIL_SENSOR,
                         [HIL_GPS], ODOMETRY, HIL_STATE_QUATERNION
    autopilot -> plant   HIL_ACTUATOR_CONTROLS answering t_k (time_usec >= t_k)
    plant                holds that command over n physics steps, then sends t_{k+1}

which is the in-process loop's sequence exactly (read the estimate at t_k, control, hold
for n steps), so a lockstep flight over the link is the in-process flight up to float32
rounding. One state per control step is PX4's lockstep too (one sensor message, one
actuator answer); `--sensor-rate` equal to `--rate` sends every physics step. time_usec is
the only clock: nothing advances until the answer arrives. An answer that never comes (a
frame lost to line noise on UDP or serial) is asked for again by resending the same step
after `--resend-timeout`; an answer with an older time_usec is stale and ignored. A
rejected answer (non-finite or out-of-range controls) still completes the step, with the
last good command, so a broken autopilot cannot stall the plant and NaN never reaches it.

Real time (`--realtime [--speed F]`): physics steps are paced by the monotonic clock
(F times real time), each with the latest valid command; state goes out every sensor step.
Simulated time starts with the first autopilot; when the autopilot goes away the motors stop
(an ESC losing its signal) and the vehicle falls, as hardware would. When the plant falls
behind the clock (its process was not scheduled) it catches up, stepping back to back with
the command it has, so simulated time stays wall time and the autopilot meets the gap as a
real vehicle would meet a stall of its flight computer; gaps are counted (`caught_up=`).
Of the steps caught up on, only the newest sends its state snapshots (ODOMETRY,
HIL_STATE_QUATERNION, ESC_STATUS): the older ones are superseded before they could arrive,
and on a serial line they would only queue behind each other and delay the newest by tens
of milliseconds. Streams a receiver integrates (HIL_SENSOR, HIL_GPS) go out for every
step. A gap longer than `--max-lag-ms` (100 ms) is not caught up: simulated time slips by
it, as Gazebo's does when it cannot keep up, rather than flying that long on a command
nobody could update. A small `--max-lag-ms` makes the simulated world stand still whenever
its simulator does (a machine that pauses every process at once, as some virtual machines
do). The slipped time is counted (`slipped=` in the status line; the real-time factor
shows it too).

Message rates: ODOMETRY, HIL_STATE_QUATERNION and HIL_SENSOR every step (in HIL_SENSOR the
IMU every step, mag at 100 Hz, baro at 50 Hz, as `fields_updated` says), HIL_GPS at 10 Hz
(`--gps-rate`), ESC_STATUS at 50 Hz (`--esc-rate`; 0 turns either off), EXTENDED_SYS_STATE
on change and at 1 Hz; messages of one step go out in one write, ODOMETRY before
HIL_STATE_QUATERNION so that a reader knows at once which one carries the state.
SET_MESSAGE_INTERVAL (COMMAND_LONG 511) changes the rate of HIL_SENSOR, HIL_GPS,
HIL_STATE_QUATERNION, ODOMETRY and ESC_STATUS (PX4 asks for HIL_STATE_QUATERNION this way;
octo-autopilot turns off the two it does not read).

Lockstep speed (`--speed F`, as PX4_SIM_SPEED_FACTOR): the next state goes out no earlier
than F simulated seconds per wall second allow, measured from the first state, so the
simulation runs at F times real time however fast the autopilot answers (`octo-sim up`
uses 1); `max` (the default) sends it as soon as the answer is in. A plant that falls
more than `--max-lag-ms` behind that pace (its machine stalled) slips, as in real time,
instead of rushing to catch up.

Both modes: HEARTBEAT at 1 Hz of wall time; a short status line on stderr (simulated time,
real-time factor, and only the problem counters that are not zero) every
`--status-interval` s and as soon as a problem counter moves; the full counters on exit and
on SIGUSR1; clean exit on SIGINT/SIGTERM. A disconnected autopilot is waited for; `--reset-on-connect`
starts every new connection with the vehicle on the ground at t = 0. Bytes that are not
MAVLink, bad CRCs, unknown messages and bad controls are counted, never fatal.

Speed: in lockstep the two processes strictly alternate, so what costs is waking each other
up. Either put both on one CPU (`--cpu N` to both: same-CPU wake-ups are cheap, 9.6x real
time for the circle here), or give each a CPU of its own and let both poll (`--cpu A
--spin-us 300` here, `--cpu B --spin-us 300` to octo-autopilot: 15x), as `octo-sim demo
--sim-link-only` does on a machine with two cores (gcs_tools.orchestrator.stack.lockstep_placement).
"""
from __future__ import annotations

import argparse
import math
import signal
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol, TextIO

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from octo_core.airframe import Airframe, AirframeError, load_airframe
from octo_core.geodesy import DEFAULT_HOME, Home, LocalTangentPlane, parse_home
from octo_core.loop_stats import RowBuffer
from octo_core.ports import SIM_PORT
from octo_core.sim_link_messages import (
    MSG_ID_ESC_STATUS,
    MSG_ID_HIL_GPS,
    MSG_ID_HIL_SENSOR,
    MSG_ID_HIL_STATE_QUATERNION,
    MSG_ID_ODOMETRY,
    SIM_COMPID,
    SIM_SYSID,
    seconds_from_time_usec,
)
from octo_core.state import VehicleState, euler_from_quaternions
from octo_core.transport import Endpoint, MavlinkPort, open_link, parse_endpoint, pin_to_cpu, report_dropped
from sitl import hil_messages as hil
from sitl.hil_messages import ActuatorDecoder
from sitl.pacing import LockstepPacer, format_speed, parse_speed
from sitl.sensors import BARO_RATE_HZ, GPS_RATE_HZ, MAG_RATE_HZ, SensorModel

PROG = "octo-sitl"
DEFAULT_LISTEN = f"tcpin:127.0.0.1:{SIM_PORT}"
PROFILES = ("ideal", "realistic")
HEARTBEAT_PERIOD_S = 1.0
PROBLEM_CHECK_S = 0.5  # how often the status line looks for moved problem counters
# ESC telemetry rate: the spec recommends ~10 Hz for ESC_STATUS; 50 Hz resolves motor
# transients of the realistic profile (tau = 20 ms) and keeps two of every 10 exchanges'
# messages off the lockstep hot path. SET_MESSAGE_INTERVAL can ask for every step.
ESC_RATE_HZ = 50.0
LANDED_REFRESH_USEC = 1_000_000  # EXTENDED_SYS_STATE at least once a simulated second
STREAM_IDS = (MSG_ID_HIL_SENSOR, MSG_ID_HIL_GPS, MSG_ID_HIL_STATE_QUATERNION, MSG_ID_ODOMETRY,
              MSG_ID_ESC_STATUS)


class PlantLike(Protocol):
    """What the session needs of sitl.plant.Plant."""

    dt: float

    landed: bool

    @property
    def rotor_speeds(self) -> np.ndarray: ...
    def step(self, motor_commands: np.ndarray, n_steps: int = 1) -> None: ...
    def truth(self) -> VehicleState: ...
    def truth_array(self) -> np.ndarray: ...
    def measured_array(self) -> np.ndarray: ...
    def reset(self) -> None: ...


@dataclass
class SessionConfig:
    """Rates and mode of the exchange."""

    physics_rate_hz: float = 1000.0
    sensor_rate_hz: float = 500.0
    lockstep: bool = True
    gps_rate_hz: float = GPS_RATE_HZ  # 0: off
    esc_rate_hz: float = ESC_RATE_HZ  # 0: off

    def steps_per_exchange(self) -> int:
        ratio = self.physics_rate_hz / self.sensor_rate_hz
        n = int(round(ratio))
        if n < 1 or abs(ratio - n) > 1e-9:
            raise ValueError(f"physics rate {self.physics_rate_hz} Hz must be a whole multiple of "
                             f"the sensor rate {self.sensor_rate_hz} Hz")
        return n

    def exchange_usec(self) -> int:
        usec = 1e6 / self.sensor_rate_hz
        if abs(usec - round(usec)) > 1e-6:
            raise ValueError(f"sensor rate {self.sensor_rate_hz} Hz must give a whole number of "
                             "microseconds per step")
        return int(round(usec))


@dataclass
class SessionCounters:
    """What the exchange did."""

    exchanges: int = 0
    physics_steps: int = 0
    answers: int = 0
    stale_answers: int = 0
    rejected_commands: int = 0
    resends: int = 0
    heartbeats_in: int = 0
    commands_in: int = 0
    ignored: int = 0  # well-formed messages the simulator has no use for
    resets: int = 0
    slips: int = 0  # real time: gaps longer than --max-lag-ms that simulated time skipped
    slipped_s: float = 0.0  # ... and their total wall time
    catch_ups: int = 0  # real time: gaps of more than two physics steps caught up on
    max_catch_up_s: float = 0.0  # ... the longest
    superseded: int = 0  # real time: state snapshots of caught-up steps not sent (a newer one went)
    handler_errors: int = 0  # messages dropped because handling them raised (a bug: reported)


# Real time, catching up: state snapshots a newer step replaces before they could be used.
SUPERSEDED_WHEN_LATE = frozenset({MSG_ID_ODOMETRY, MSG_ID_HIL_STATE_QUATERNION, MSG_ID_ESC_STATUS})


@dataclass(frozen=True)
class TruthRow:
    """The plant's truth at one step, as plant.csv records it."""

    x: np.ndarray  # [pos3, vel3, quat4, rates3]
    rotor_speeds: np.ndarray
    landed: bool


class SimulatorSession:
    """Plant, sensors and the exchange state machine; no sockets, so tests can drive it.

    The I/O loop calls `handle(msg)` for every message received, `pending_batch()` for the
    messages of the step waiting to go out, and `advance()` / `step_realtime()` to move the
    plant on.
    """

    def __init__(self, plant: PlantLike, airframe: Airframe, ltp: LocalTangentPlane,
                 profile: str = "ideal", seed: int = 0, config: SessionConfig | None = None) -> None:
        self.plant = plant
        self.airframe = airframe
        self.ltp = ltp
        self.profile = profile
        self.seed = seed
        self.config = config or SessionConfig()
        self.n_sub = self.config.steps_per_exchange()
        self.exchange_usec = self.config.exchange_usec()
        self.counters = SessionCounters()
        self.decoder = ActuatorDecoder(airframe.n_rotors)
        self.intervals = self._default_intervals()
        self.reset_counter = 0
        self.streaming = False
        self._reset_exchange()

    # --- set-up ---------------------------------------------------------------------
    def _default_intervals(self) -> dict[int, int]:
        """Stream intervals in exchanges (0 = off): every step; HIL_GPS and ESC_STATUS at their rates."""
        every = {i: 1 for i in STREAM_IDS}
        for msg_id, rate in ((MSG_ID_HIL_GPS, self.config.gps_rate_hz),
                             (MSG_ID_ESC_STATUS, self.config.esc_rate_hz)):
            every[msg_id] = max(1, int(round(self.config.sensor_rate_hz / rate))) if rate > 0 else 0
        return every

    def _reset_exchange(self) -> None:
        self.k = 0
        self.command = np.zeros(self.airframe.n_rotors)
        self.command_time_usec: int | None = None
        self.answered = False
        self.sensors = SensorModel(self.ltp, self.profile, self.seed)
        self._batch: list[mavlink.MAVLink_message] | None = None
        self._last_landed: bool | None = None
        self._last_landed_usec = -LANDED_REFRESH_USEC
        self._mag_due = self._baro_due = 0
        self.last_truth: TruthRow | None = None

    def reset(self) -> None:
        """Vehicle back on the ground at t = 0 (a new flight; ODOMETRY reset_counter + 1)."""
        self.plant.reset()
        self.decoder = ActuatorDecoder(self.airframe.n_rotors)
        self.reset_counter += 1
        self.counters.resets += 1
        self._reset_exchange()

    @property
    def time_usec(self) -> int:
        """Simulated time of the current step (the one whose state goes out next)."""
        return self.k * self.exchange_usec

    def peer_lost(self) -> None:
        """The autopilot went away: wait for the next HEARTBEAT; motors stop (ESC signal loss)."""
        self.streaming = False
        self.command = np.zeros(self.airframe.n_rotors)

    # --- incoming -------------------------------------------------------------------
    def handle(self, msg: mavlink.MAVLink_message) -> list[mavlink.MAVLink_message]:
        """Absorb one message; returns replies (COMMAND_ACK) to send."""
        msg_id = msg.get_msgId()
        if msg_id == mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS:
            self._on_actuators(msg)
        elif msg_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            self.counters.heartbeats_in += 1
            self.streaming = True
        elif msg_id == mavlink.MAVLINK_MSG_ID_COMMAND_LONG:
            self.counters.commands_in += 1
            return [self._on_command(msg)]
        else:
            self.counters.ignored += 1
        return []

    def _on_actuators(self, msg: mavlink.MAVLink_message) -> None:
        cmd = self.decoder.decode(msg)
        if not cmd.valid:
            self.counters.rejected_commands += 1
        if self.config.lockstep:
            if self.answered or cmd.time_usec < self.time_usec:
                self.counters.stale_answers += 1
                return
            self.answered = True
        self.counters.answers += 1
        self.command = cmd.motors
        if cmd.valid:
            self.command_time_usec = self.time_usec

    def _on_command(self, msg: mavlink.MAVLink_message) -> mavlink.MAVLink_command_ack_message:
        """COMMAND_LONG: SET_MESSAGE_INTERVAL (511) for the streamed messages; others unsupported."""
        result = mavlink.MAV_RESULT_UNSUPPORTED
        if msg.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            msg_id, interval_us = int(msg.param1) if math.isfinite(msg.param1) else -1, msg.param2
            if msg_id not in STREAM_IDS or not math.isfinite(interval_us):
                result = mavlink.MAV_RESULT_DENIED
            else:
                if interval_us < 0:
                    self.intervals[msg_id] = 0
                elif interval_us == 0:
                    self.intervals[msg_id] = self._default_intervals()[msg_id]
                else:
                    self.intervals[msg_id] = max(1, int(round(interval_us / self.exchange_usec)))
                result = mavlink.MAV_RESULT_ACCEPTED
        return mavlink.MAVLink_command_ack_message(msg.command, result, 0, 0,
                                                   msg.get_srcSystem(), msg.get_srcComponent())

    # --- outgoing -------------------------------------------------------------------
    def _due(self, msg_id: int) -> bool:
        every = self.intervals[msg_id]
        return every > 0 and self.k % every == 0

    def pending_batch(self) -> list[mavlink.MAVLink_message]:
        """The messages of the current step (built once, so a resend repeats them exactly)."""
        if self._batch is None:
            self._batch = self._build_batch()
        return self._batch

    def _build_batch(self) -> list[mavlink.MAVLink_message]:
        t_us = self.time_usec
        plant = self.plant
        truth_x = plant.truth_array()
        rotor_speeds, landed = plant.rotor_speeds.copy(), bool(plant.landed)
        if not (np.isfinite(truth_x).all() and np.isfinite(rotor_speeds).all()):
            raise FloatingPointError(f"plant state is not finite at t = {seconds_from_time_usec(t_us)} s")
        # The estimate [pos, vel, quat, rates], drawn once per step exactly as the in-process loop does.
        estimate = plant.measured_array()
        self.last_truth = TruthRow(truth_x, rotor_speeds, landed)
        out: list[mavlink.MAVLink_message] = []
        if self._due(MSG_ID_ESC_STATUS):
            out += hil.esc_status(rotor_speeds, t_us)
        if landed != self._last_landed or t_us - self._last_landed_usec >= LANDED_REFRESH_USEC:
            out.append(hil.extended_sys_state(landed))
            self._last_landed, self._last_landed_usec = landed, t_us
        sensors_due = [m for m in (MSG_ID_HIL_SENSOR, MSG_ID_HIL_GPS, MSG_ID_HIL_STATE_QUATERNION) if self._due(m)]
        truth = plant.truth() if sensors_due else None  # the full record (specific force) only when used
        if truth is not None and MSG_ID_HIL_SENSOR in sensors_due:
            out.append(self._hil_sensor(truth, t_us))
        if truth is not None and MSG_ID_HIL_GPS in sensors_due:
            out.append(hil.hil_gps(self.sensors.gps(truth), t_us))
        if self._due(MSG_ID_ODOMETRY):
            out.append(hil.odometry(estimate, t_us, self.reset_counter))
        if truth is not None and MSG_ID_HIL_STATE_QUATERNION in sensors_due:
            out.append(hil.hil_state_quaternion(truth, t_us, self.ltp))
        return out

    def _hil_sensor(self, truth: VehicleState, t_us: int) -> mavlink.MAVLink_hil_sensor_message:
        """HIL_SENSOR with the IMU every time, mag at MAG_RATE_HZ, baro at BARO_RATE_HZ."""
        fields = hil.FIELDS_IMU
        if t_us >= self._mag_due:
            fields |= hil.FIELDS_MAG
            self._mag_due = t_us + int(round(1e6 / MAG_RATE_HZ))
        if t_us >= self._baro_due:
            fields |= hil.FIELDS_BARO
            self._baro_due = t_us + int(round(1e6 / BARO_RATE_HZ))
        return hil.hil_sensor(self.sensors.imu(truth), t_us, fields)

    # --- advancing ------------------------------------------------------------------
    def advance(self) -> None:
        """Lockstep: the answer for t_k is in; hold it over n physics steps and move to t_{k+1}."""
        self.plant.step(self.command, self.n_sub)
        self.counters.physics_steps += self.n_sub
        self._next_exchange()

    def step_realtime(self) -> bool:
        """Real time: one physics step with the latest command; True when a new exchange begins."""
        self.plant.step(self.command, 1)
        self.counters.physics_steps += 1
        if self.counters.physics_steps % self.n_sub == 0:
            self._next_exchange()
            return True
        return False

    def _next_exchange(self) -> None:
        self.k += 1
        self.counters.exchanges += 1
        self.answered = False
        self._batch = None

    def command_age_s(self) -> float | None:
        """Simulated time since the last valid command arrived (None before any)."""
        if self.command_time_usec is None:
            return None
        return seconds_from_time_usec(self.time_usec - self.command_time_usec)


class PlantLog:
    """plant.csv: the plant's truth at every exchange, in the time series' column names.

    Columns t, x..r and w1..wN as TIMESERIES_COLUMNS names them, then the command u1..uN
    held from t and `landed`; numbers as `%.12g` like the time series. Rows are kept in
    memory and written on close (after SIGINT/SIGTERM too), so that formatting text stays
    off the lockstep exchange.
    """

    def __init__(self, path: Path, n_rotors: int) -> None:
        self.path = path
        self.n = n_rotors
        self._rows = RowBuffer(15 + 2 * n_rotors)
        path.open("w").close()  # fail now, not at the end, if the file cannot be written

    def write(self, t: float, truth: TruthRow, command: np.ndarray) -> None:
        n = self.n
        row = self._rows.next_row()
        row[0] = t
        row[1:14] = truth.x
        row[14:14 + n] = truth.rotor_speeds
        row[14 + n:14 + 2 * n] = command
        row[14 + 2 * n] = float(truth.landed)

    def close(self) -> None:
        n = self.n
        names = ["t", "x", "y", "z", "vx", "vy", "vz", "roll", "pitch", "yaw", "p", "q", "r",
                 *(f"w{i + 1}" for i in range(n)), *(f"u{i + 1}" for i in range(n)), "landed"]
        a = self._rows.values
        euler = euler_from_quaternions(a[:, 7:11])
        table = np.column_stack((a[:, :7], euler, a[:, 11:]))
        row_format = ",".join(["%.12g"] * len(names))
        with self.path.open("w", encoding="ascii", newline="\n") as fh:
            fh.write(",".join(names) + "\n")
            if len(table):
                fh.write("\n".join(row_format % tuple(row) for row in table.tolist()) + "\n")


@dataclass
class ServerOptions:
    """Everything `octo-sitl` takes from its command line."""

    listen: Endpoint
    airframe_path: str | None = None
    profile: str = "ideal"
    seed: int = 0
    mass_scale: float = 1.0
    rate_hz: float = 1000.0
    sensor_rate_hz: float = 500.0
    home: Home = DEFAULT_HOME
    realtime: bool = False
    speed: float | None = None  # simulated s per wall s; None: inf (as fast as answered) in lockstep, 1 in real time
    reset_on_connect: bool = False
    log_path: str | None = None
    status_interval_s: float = 5.0
    resend_timeout_s: float = 0.5
    spin_s: float = 0.0
    max_lag_s: float = 0.1
    gps_rate_hz: float = GPS_RATE_HZ
    esc_rate_hz: float = ESC_RATE_HZ

    def __post_init__(self) -> None:
        if self.speed is None:
            self.speed = 1.0 if self.realtime else math.inf

    @property
    def pace(self) -> float:
        """`speed` as resolved at construction (a float, never None)."""
        assert self.speed is not None
        return self.speed


class SimulatorServer:
    """The I/O loop around a SimulatorSession: link, clocks, heartbeats, status, log."""

    def __init__(self, session: SimulatorSession, port: MavlinkPort, options: ServerOptions,
                 log: PlantLog | None = None, out: TextIO = sys.stderr) -> None:
        self.session = session
        self.port = port
        self.options = options
        self.log = log
        self.out = out
        self.running = True
        self._generation = port.link.generation
        self._was_connected = port.link.connected
        self._next_heartbeat = 0.0
        self._next_status = time.monotonic() + options.status_interval_s
        self._status_wall, self._status_t = time.monotonic(), 0.0
        self._sent_at = 0.0
        self._batch_sent = False
        self._send_at = 0.0  # lockstep: the pending state goes out at this wall time (pacing)
        self._logged_k = -1
        self.pacer = LockstepPacer(options.pace, options.max_lag_s)
        self._problems_shown = self.problem_counts()
        self._next_problem_check = 0.0

    def stop(self, *_: object) -> None:
        self.running = False

    # --- pieces of one loop pass ----------------------------------------------------
    def _heartbeat(self, now: float) -> None:
        if now >= self._next_heartbeat and self.port.link.connected:
            self.port.send(mavlink.MAVLink_heartbeat_message(
                mavlink.MAV_TYPE_GENERIC, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                mavlink.MAV_STATE_ACTIVE, 3))
            self._next_heartbeat = now + HEARTBEAT_PERIOD_S

    def _watch_connection(self) -> None:
        link = self.port.link
        if link.generation != self._generation:
            self._generation = link.generation
            self.session.peer_lost()
            if self.options.reset_on_connect and self.session.counters.exchanges > 0:
                self.session.reset()
            self._batch_sent = False
            self._send_at = 0.0
            self.pacer.restart()
            self._next_heartbeat = 0.0
            peer = getattr(link, "peer", None)
            self.print(f"autopilot connected{f' from {peer[0]}:{peer[1]}' if peer else ''} on {link.describe()}")
        elif self._was_connected and not link.connected:
            self.session.peer_lost()
            self._batch_sent = False
            self.print("autopilot disconnected; waiting for the next one")
        self._was_connected = link.connected

    def _receive(self, timeout_s: float, spin_s: float = 0.0) -> None:
        msgs = self.port.receive(timeout_s, spin_s)
        self._watch_connection()  # before handling: a new peer's first HEARTBEAT must count
        for msg in msgs:
            try:
                replies = self.session.handle(msg)
            except Exception as exc:  # whatever the autopilot sends, the plant keeps running
                c = self.session.counters
                c.handler_errors += 1
                report_dropped(self.print, c.handler_errors, msg, exc)
                continue
            if replies:
                self.port.send(*replies)

    def _send_pending(self, now: float) -> None:
        self.port.send(*self.session.pending_batch())
        self._sent_at = now
        self._batch_sent = True

    def _log_row(self) -> tuple[float, TruthRow, np.ndarray] | None:
        """plant.csv row for the current step (truth at t_k, the command held from t_k), once per step."""
        s = self.session
        if self.log is None or self._logged_k == s.k or s.last_truth is None:
            return None
        self._logged_k = s.k
        return seconds_from_time_usec(s.time_usec), s.last_truth, s.command

    def _write_log(self, row: tuple[float, TruthRow, np.ndarray] | None) -> None:
        if row is not None and self.log is not None:
            self.log.write(*row)

    def _log_step(self) -> None:
        self._write_log(self._log_row())

    def _rtf(self, t: float, now: float) -> float:
        rtf = (t - self._status_t) / (now - self._status_wall) if now > self._status_wall else 0.0
        self._status_t, self._status_wall = t, now
        return rtf

    def problem_counts(self) -> dict[str, int | float]:
        """The counters that mean something went wrong (zero on a clean run)."""
        c, lc = self.session.counters, self.port.counters
        return {"stale": c.stale_answers, "rejected": c.rejected_commands, "resends": c.resends,
                "caught_up": c.catch_ups, "slipped": c.slips + self.pacer.slips, "dropped": lc.send_dropped,
                "garbage_bytes": lc.garbage_bytes, "bad_crc": lc.bad_crc, "bad_frames": lc.bad_frames,
                "unknown": lc.unknown, "handler_errors": c.handler_errors}

    def short_status(self) -> str:
        """Simulated time, real-time factor since the last line, and the problems that are not zero."""
        now, t = time.monotonic(), seconds_from_time_usec(self.session.time_usec)
        problems = " ".join(f"{k}={v}" for k, v in self.problem_counts().items() if v)
        link = "autopilot connected" if self.port.link.connected else "waiting for an autopilot"
        return f"t={t:.1f} s rtf={self._rtf(t, now):.2f}x {link}" + (f"; {problems}" if problems else "")

    def status_line(self) -> str:
        """Every counter: simulated time, real-time factor since the last line, traffic, errors, command age."""
        s, c, lc = self.session, self.session.counters, self.port.counters
        now, t = time.monotonic(), seconds_from_time_usec(s.time_usec)
        rtf = self._rtf(t, now)
        age = s.command_age_s()
        return (f"t={t:.3f} s rtf={rtf:.2f}x in={lc.messages_in} out={lc.messages_out} "
                f"answers={c.answers} stale={c.stale_answers} rejected={c.rejected_commands} "
                f"resends={c.resends} caught_up={c.catch_ups}/max {c.max_catch_up_s * 1e3:.0f} ms "
                f"superseded={c.superseded} "
                f"slipped={c.slipped_s + self.pacer.slipped_s:.3f}s/{c.slips + self.pacer.slips} "
                f"dropped={lc.send_dropped} garbage={lc.garbage_bytes}B "
                f"bad_crc={lc.bad_crc} bad_frames={lc.bad_frames} unknown={lc.unknown} "
                f"handler_errors={c.handler_errors} "
                f"cmd_age={'-' if age is None else f'{age * 1e3:.0f} ms'}")

    def print(self, text: str) -> None:
        print(f"{PROG}: {text}", file=self.out, flush=True)

    def _status(self, now: float) -> None:
        """The short line every --status-interval, and at once (at most once a second) when a
        problem counter moves."""
        if now < self._next_problem_check and now < self._next_status:
            return  # the loop passes here every exchange: look at the counters twice a second
        self._next_problem_check = now + PROBLEM_CHECK_S
        problems = self.problem_counts()
        moved = problems != self._problems_shown and now >= self._next_status - self.options.status_interval_s + 1.0
        if now >= self._next_status or moved:
            self._problems_shown = problems
            self.print(self.short_status())
            self._next_status = now + self.options.status_interval_s

    # --- the loops ------------------------------------------------------------------
    def run(self) -> None:
        """Serve until stop() (a signal handler calls it)."""
        try:
            if self.options.realtime:
                self._run_realtime()
            else:
                self._run_lockstep()
        finally:
            if self.log is not None:
                self.log.close()
            self.print("stopped; " + self.status_line())

    def _run_lockstep(self) -> None:
        s = self.session
        while self.running:
            now = time.monotonic()
            self._heartbeat(now)
            self._status(now)
            timeout, spin = 0.05, 0.0
            if s.streaming:
                if not self._batch_sent:
                    if now >= self._send_at:
                        self._send_pending(now)
                elif now - self._sent_at > self.options.resend_timeout_s:
                    s.counters.resends += 1
                    self._send_pending(now)
                if self._batch_sent:  # waiting for the answer
                    timeout, spin = min(0.05, self.options.resend_timeout_s), self.options.spin_s
                else:  # paced: the next state is due later
                    timeout = min(0.05, max(0.0, self._send_at - time.monotonic()))
            self._receive(timeout, spin)
            if s.streaming and s.answered:
                row = self._log_row()
                s.advance()
                now = time.monotonic()
                self._send_at = self.pacer.due(seconds_from_time_usec(s.time_usec), now)
                if self._send_at <= now:
                    self._send_pending(now)  # the next state first: the autopilot waits for it
                else:
                    self._batch_sent = False
                self._write_log(row)

    def _run_realtime(self) -> None:
        s = self.session
        step_s = 1.0 / (self.options.rate_hz * self.options.pace)
        max_lag_s = max(self.options.max_lag_s, step_s)
        next_step: float | None = None
        catching_up = False
        while self.running:
            now = time.monotonic()
            self._heartbeat(now)
            self._status(now)
            if s.streaming and next_step is None:  # simulated time starts with the first autopilot
                next_step = now
                self._send_pending(now)
                self._log_step()
            if next_step is not None:
                lag = now - next_step
                if lag > max_lag_s:  # this process did not run (machine stalled): slip, do not catch up
                    s.counters.slips += 1
                    s.counters.slipped_s += lag
                    next_step = now
                elif lag > 2 * step_s:
                    if not catching_up:  # a new gap (one gap may take several passes)
                        s.counters.catch_ups += 1
                    s.counters.max_catch_up_s = max(s.counters.max_catch_up_s, lag)
                catching_up = lag > 2 * step_s
                steps = 0
                newest: list[mavlink.MAVLink_message] | None = None
                while now >= next_step and steps < 10 * s.n_sub:  # then read the link again
                    if s.step_realtime() and s.streaming:
                        if newest is not None:  # caught up past it: its snapshots are superseded
                            kept = [m for m in newest if m.get_msgId() not in SUPERSEDED_WHEN_LATE]
                            s.counters.superseded += len(newest) - len(kept)
                            if kept:
                                self.port.send(*kept)
                        newest = s.pending_batch()
                        self._log_step()
                    next_step += step_s
                    steps += 1
                if newest is not None:
                    self._send_pending(now)
                timeout = max(0.0, next_step - time.monotonic())
            else:
                timeout = 0.05
            self._receive(min(timeout, 0.05))


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=PROG, description=(
        "Coaxial octorotor SITL plant behind a PX4-style simulator MAVLink link "
        "(HIL_SENSOR, HIL_GPS, HIL_STATE_QUATERNION, ODOMETRY out; HIL_ACTUATOR_CONTROLS in)."))
    p.add_argument("--listen", default=DEFAULT_LISTEN, metavar="CONN",
                   help="where to serve: HOST:PORT or tcpin:HOST:PORT (TCP), udpin:HOST:PORT, "
                        "udp:HOST:PORT, serial:DEVICE:BAUD (default: %(default)s; port 0 picks a free one); "
                        "tcp:HOST:PORT is refused, as it names a client that connects out")
    p.add_argument("--airframe", metavar="PATH", default=None,
                   help="airframe TOML (default: the packaged paper airframe)")
    p.add_argument("--profile", choices=PROFILES, default="ideal", help="plant profile (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="random seed of noise (default: %(default)s)")
    p.add_argument("--mass-scale", type=float, default=1.0, metavar="F",
                   help="plant mass times F, unknown to the autopilot (default: %(default)s)")
    p.add_argument("--rate", type=float, default=1000.0, metavar="HZ",
                   help="physics rate (default: %(default)g)")
    p.add_argument("--sensor-rate", type=float, default=500.0, metavar="HZ",
                   help="state/sensor messages per simulated second, one exchange each; must divide "
                        "--rate (default: %(default)g, the controller's rate)")
    p.add_argument("--home", default=None, metavar="LAT,LON,ALT",
                   help=f"home position, deg, deg, m AMSL (default: {DEFAULT_HOME.lat_deg},"
                        f"{DEFAULT_HOME.lon_deg},{DEFAULT_HOME.alt_m})")
    p.add_argument("--realtime", action="store_true",
                   help="pace by the wall clock instead of lockstep (default: lockstep)")
    p.add_argument("--speed", type=_speed, default=None, metavar="F|max",
                   help="simulated seconds per wall second: a number > 0, or max (lockstep only: as fast "
                        "as the autopilot answers) (default: max in lockstep, 1 with --realtime)")
    p.add_argument("--max-lag-ms", type=float, default=100.0, metavar="MS",
                   help="with --realtime or a lockstep --speed: catch up on at most MS of wall time the "
                        "plant fell behind; a longer gap (the machine stalled) makes simulated time slip by "
                        "it instead (default: %(default)g)")
    p.add_argument("--gps-rate", type=float, default=GPS_RATE_HZ, metavar="HZ",
                   help="HIL_GPS messages per simulated second, 0 = off (default: %(default)g)")
    p.add_argument("--esc-rate", type=float, default=ESC_RATE_HZ, metavar="HZ",
                   help="ESC_STATUS updates (two messages each, rotors 1-4 and 5-8) per simulated second, "
                        "0 = off (default: %(default)g)")
    p.add_argument("--reset-on-connect", action="store_true",
                   help="put the vehicle back on the ground at t = 0 for every new connection (default: off)")
    p.add_argument("--log", metavar="FILE", default=None,
                   help="write the plant's truth (plant.csv format) to FILE (default: none)")
    p.add_argument("--status-interval", type=float, default=5.0, metavar="S",
                   help="seconds between status lines (default: %(default)s)")
    p.add_argument("--resend-timeout", type=float, default=0.5, metavar="S",
                   help="lockstep: resend the pending step after S s without an answer (default: %(default)s)")
    p.add_argument("--cpu", type=int, default=None, metavar="N",
                   help="run on CPU N only; in lockstep either give octo-autopilot the same N (the exchange "
                        "alternates, and same-CPU wake-ups are cheap) or another CPU and --spin-us to both "
                        "(default: any CPU)")
    p.add_argument("--spin-us", type=float, default=0.0, metavar="US",
                   help="lockstep: poll the link this long for the answer before sleeping in select(); "
                        "helps only when each process has a core of its own (default: %(default)g)")
    return p


def _speed(text: str) -> float:
    try:
        return parse_speed(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def options_from_args(args: argparse.Namespace) -> ServerOptions:
    """Validate parsed arguments into ServerOptions (ValueError names the bad one)."""
    for name in ("mass_scale", "rate", "sensor_rate", "status_interval", "resend_timeout"):
        value = getattr(args, name)
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"--{name.replace('_', '-')} must be a positive number, got {value}")
    for name in ("spin_us", "max_lag_ms", "gps_rate", "esc_rate"):
        value = getattr(args, name)
        if not (math.isfinite(value) and value >= 0):
            raise ValueError(f"--{name.replace('_', '-')} must be a number >= 0, got {value}")
    for name in ("gps_rate", "esc_rate"):
        value = getattr(args, name)
        if value > args.sensor_rate:
            raise ValueError(f"--{name.replace('_', '-')} {value:g} exceeds --sensor-rate {args.sensor_rate:g}")
    if args.seed < 0:  # numpy's generators take seeds >= 0
        raise ValueError(f"--seed must be an integer >= 0, got {args.seed}")
    if args.realtime and args.speed is not None and math.isinf(args.speed):
        raise ValueError("--speed max needs lockstep: drop --realtime, or give a number")
    scheme, _, where = args.listen.strip().partition(":")
    if scheme == "tcp":  # tcp: connects out wherever a connection string is read (octo-autopilot --sim)
        raise ValueError(f"--listen tcp:{where} would connect out, not listen: give tcpin:{where} to serve on TCP")
    return ServerOptions(
        listen=parse_endpoint(args.listen, default_scheme="tcpin"),
        airframe_path=args.airframe, profile=args.profile, seed=args.seed,
        mass_scale=args.mass_scale, rate_hz=args.rate, sensor_rate_hz=args.sensor_rate,
        home=parse_home(args.home) if args.home else DEFAULT_HOME,
        realtime=args.realtime, speed=args.speed, reset_on_connect=args.reset_on_connect,
        log_path=args.log, status_interval_s=args.status_interval, resend_timeout_s=args.resend_timeout,
        spin_s=args.spin_us * 1e-6, max_lag_s=args.max_lag_ms * 1e-3,
        gps_rate_hz=args.gps_rate, esc_rate_hz=args.esc_rate)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of octo-sitl; returns the exit code (2: bad options, 3: plant failure)."""
    args = build_parser().parse_args(argv)
    try:
        opts = options_from_args(args)
        airframe = load_airframe(opts.airframe_path)
        config = SessionConfig(opts.rate_hz, opts.sensor_rate_hz, lockstep=not opts.realtime,
                               gps_rate_hz=opts.gps_rate_hz, esc_rate_hz=opts.esc_rate_hz)
        config.steps_per_exchange()
        config.exchange_usec()
        if args.cpu is not None:
            pin_to_cpu(args.cpu)
        log = PlantLog(Path(opts.log_path), airframe.n_rotors) if opts.log_path else None
    except (ValueError, AirframeError, OSError) as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    from sitl.plant import Plant

    plant = Plant(airframe, profile=opts.profile, seed=opts.seed, mass_scale=opts.mass_scale,
                  rate_hz=opts.rate_hz)
    plant.warm_up()  # compiled before it listens: "listening" means ready to step at once
    session = SimulatorSession(plant, airframe, LocalTangentPlane(opts.home), opts.profile, opts.seed, config)
    try:
        link = open_link(opts.listen)
    except OSError as exc:
        print(f"{PROG}: error: cannot open {opts.listen}: {exc}", file=sys.stderr)
        if log is not None:
            log.close()
        return 2
    port = MavlinkPort(link, SIM_SYSID, SIM_COMPID)
    server = SimulatorServer(session, port, opts, log)
    signal.signal(signal.SIGINT, server.stop)
    signal.signal(signal.SIGTERM, server.stop)
    signal.signal(signal.SIGUSR1, lambda *_: server.print(server.status_line()))
    mode = f"real time x{opts.pace:g}" if opts.realtime else f"lockstep, speed {format_speed(opts.pace)}"
    # The first stdout line names the address actually bound (useful with port 0).
    print(f"{PROG}: listening on {link.describe()} ({mode}, physics {opts.rate_hz:g} Hz, "
          f"sensors {opts.sensor_rate_hz:g} Hz, profile {opts.profile}, airframe {airframe.name})", flush=True)
    try:
        server.run()
    except FloatingPointError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 3
    finally:
        port.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
