"""The autopilot's fixed-rate loop over the simulator link: control, failsafe, record.

`FlightLoop` is the logic (no sockets, no clocks of its own): given a state, or the news
that there is none, it runs the ABSMC and returns the rotor commands. The runners wire it
to a MavlinkPort:

- `LockstepRunner`: control on each state message with the actual time step (simulated
  time; a simulator stepping at another rate or unevenly is fine) and answer it at once
  with HIL_ACTUATOR_CONTROLS carrying the state's time_usec and the lockstep flag.
- `RealtimeRunner`: a deadline scheduler over time.monotonic at the control rate controls
  with the latest state; it waits in select() on the link until a spin margin before the
  deadline, then spins, and skips (counts as overruns) ticks it is too late for rather than
  bursting. Time steps come from the monotonic clock; the flight's own time (reference,
  record, --duration) follows the simulator's time_usec, so a lagging simulator holds the
  reference back instead of falling behind it. The simulator's state period is the smallest
  time_usec step seen; a larger step counts the states in between as missing (lost on the
  link, or never sent: octo-sitl catching up after a stall sends only the newest), and a
  tick whose newest state arrived more than one state period plus one control period ago
  counts as late (with state at half the control rate, every other tick reuses
  the previous state, which is on time, not late).

Failsafe (declared behaviour). A state that is rejected (non-finite, implausible, unknown
frame), or in real time no fresh state for STALE_AFTER_S (100 ms of wall time), puts the
loop in failsafe: for FAILSAFE_HOLD_S (50 ms) after the last good state it repeats the
last good command (one lost or corrupted message passes unnoticed), then it commands every
rotor the nominal hover thrust m g / N (level, no torque: the controller's own safe
output). The controller's memory is untouched; when good state returns it resumes with the
time step since its last run, clipped to MAX_DT_FACTOR control periods so that the gap
does not kick its integrators. Failsafe ticks are recorded with status STATUS_BAD_STATE.

With the GCS link on, a `Commander` (autopilot.gcs) gives each tick's reference and the
armed state (`reference(t, state)` before the controller, `on_tick(...)` after it, with the
flight time t); the runners call `between_ticks` (the GCS link's non-blocking poll) after
each answer has gone out, so the link's work never delays an actuator answer.
"""
from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from autopilot.control.absmc import STATUS_BAD_STATE, AbsmcController
from autopilot.control.references import HoldReference, Trajectory, sample_trajectory
from autopilot.sim_link import StateDecoder, StateSample, actuator_controls
from octo_core.airframe import Airframe
from octo_core.loop_stats import LoopStats, RowBuffer
from octo_core.sim_link_messages import MSG_ID_HIL_SENSOR, MSG_ID_HIL_STATE_QUATERNION, SIM_COMPID, SIM_SYSID
from octo_core.state import VehicleState, euler_from_quaternions
from octo_core.transport import MavlinkPort, TcpClientLink

if TYPE_CHECKING:
    from autopilot.vehicle.commander import Commander

STALE_AFTER_S = 0.100
FAILSAFE_HOLD_S = 0.050
MAX_DT_FACTOR = 4.0
HEARTBEAT_PERIOD_S = 1.0
UNUSED_STREAMS = (MSG_ID_HIL_SENSOR, MSG_ID_HIL_STATE_QUATERNION)


def hover_command(airframe: Airframe) -> np.ndarray:
    """Motor command giving every rotor the nominal hover thrust m g / N."""
    omega = math.sqrt(airframe.hover_thrust_per_rotor_N / airframe.thrust_coefficient)
    return airframe.motor_command_from_speed(np.full(airframe.n_rotors, omega))


def warm_up(controller: AbsmcController) -> None:
    """Run the controller once on a resting state and forget it: loads the compiled kernel now,
    so that the first state of a flight is answered in microseconds, not after the JIT's ~0.5 s."""
    rest = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    controller.update_array(rest, HoldReference().at(0.0).as_array(), controller.dt)
    controller.reset()


class Recorder:
    """One time-series row per control tick, kept as arrays; columns in the in-process layout."""

    def __init__(self, n_rotors: int, n_out: int) -> None:
        self.n = n_rotors
        self._width = 1 + 13 + 12 + n_out + n_rotors + 2
        self._rows = RowBuffer(self._width)

    def add(self, t: float, meas: np.ndarray, ref: np.ndarray, out: np.ndarray,
            rotor_speeds: np.ndarray, landed: bool, status: int) -> None:
        row = self._rows.next_row()
        row[0] = t
        row[1:14] = meas
        row[14:26] = ref
        i = 26 + out.shape[0]
        row[26:i] = out
        row[i:i + self.n] = rotor_speeds if len(rotor_speeds) == self.n else np.nan  # unknown: NaN
        row[i + self.n] = float(landed)
        row[i + self.n + 1] = status

    def __len__(self) -> int:
        return len(self._rows)

    def columns(self, layout: dict[str, slice]) -> dict[str, np.ndarray]:
        """TIMESERIES_COLUMNS then EXTRA_COLUMNS, named as octo_core.timeseries names them."""
        n = self.n
        a = self._rows.values
        meas, ref = a[:, 1:14], a[:, 14:26]
        i = 26 + layout["size"].start
        out = a[:, 26:i]
        w, landed, status = a[:, i:i + n], a[:, i + n], a[:, i + n + 1]
        euler = euler_from_quaternions(meas[:, 6:10]) if len(a) else np.empty((0, 3))
        cols: dict[str, np.ndarray] = {"t": a[:, 0]}
        for j, name in enumerate(("x", "y", "z", "vx", "vy", "vz")):
            cols[name] = meas[:, j]
        for j, name in enumerate(("roll", "pitch", "yaw")):
            cols[name] = euler[:, j]
        for j, name in enumerate(("p", "q", "r")):
            cols[name] = meas[:, 10 + j]
        for j, name in enumerate(("x_ref", "y_ref", "z_ref")):
            cols[name] = ref[:, j]
        cols["yaw_ref"] = ref[:, 9]
        thr, mot = out[:, layout["thrusts"]], out[:, layout["motor"]]
        for k in range(n):
            cols[f"T{k + 1}"] = thr[:, k]
        for k in range(n):
            cols[f"w{k + 1}"] = w[:, k]
        att = out[:, layout["att_ref"]]
        cols["roll_ref"], cols["pitch_ref"] = att[:, 0], att[:, 1]
        for k in range(n):
            cols[f"u{k + 1}"] = mot[:, k]
        for j, ch in enumerate(("x", "y", "roll", "pitch", "z", "yaw")):
            cols[f"s_{ch}"] = out[:, layout["sliding"]][:, j]
        for j, ch in enumerate(("x", "y", "roll", "pitch", "z", "yaw")):
            cols[f"gamma_{ch}"] = out[:, layout["gammas"]][:, j]
        for j, name in enumerate(("T_cmd", "tau_roll", "tau_pitch", "tau_yaw")):
            cols[name] = out[:, layout["wrench"]][:, j]
        cols["landed"] = landed
        cols["status"] = status
        return cols


def _packed(state: VehicleState) -> np.ndarray:
    """[pos3, vel3, quat4, rates3]: the controller kernel's state layout."""
    return np.concatenate((state.position_ned, state.velocity_ned, state.quaternion, state.body_rates))


class ReferenceTable:
    """A trajectory sampled on the control grid t = k Δt, in chunks, as the in-process runner samples it.

    On the grid (lockstep at the nominal rate) the row is the same number the in-process run
    uses (`sample_trajectory` over k Δt); off the grid (uneven steps, real time) it is
    evaluated at t itself.
    """

    CHUNK = 4096

    def __init__(self, trajectory: Trajectory, dt: float) -> None:
        self.trajectory = trajectory
        self.dt = dt
        self._rows = np.empty((0, 12))

    def at(self, t: float) -> np.ndarray:
        k = int(round(t / self.dt))
        if k < 0 or abs(t - k * self.dt) > 1e-9:
            return sample_trajectory(self.trajectory, np.array([t]))[0]
        if k >= len(self._rows):
            n = (k // self.CHUNK + 1) * self.CHUNK
            ks = np.arange(len(self._rows), n)
            self._rows = np.vstack((self._rows, sample_trajectory(self.trajectory, ks * self.dt)))
        return self._rows[k]


@dataclass(frozen=True)
class _TickRecord:
    """What a `control` tick leaves for `finish_tick`: the record row and the statistics."""

    t: float
    t_rel: float
    state: VehicleState
    meas: np.ndarray
    ref: np.ndarray
    status: int
    compute_s: float


@dataclass
class TickResult:
    """What one control tick decided."""

    motors: np.ndarray
    status: int
    failsafe: bool


class FlightLoop:
    """ABSMC on each tick, the declared failsafe when there is no good state, and the record.

    `trajectory` None means no flight plan: disarmed (all-zero answers) until one is given;
    a `commander` instead gives the reference and the armed state (the GCS link).
    Reference time is measured from the first state of the flight.
    """

    def __init__(self, airframe: Airframe, controller: AbsmcController, rate_hz: float,
                 trajectory: Trajectory | None = None, record: bool = False,
                 commander: Commander | None = None) -> None:
        self.airframe = airframe
        self.controller = controller
        self.nominal_dt = 1.0 / rate_hz
        self.trajectory = trajectory
        self.references = ReferenceTable(trajectory or HoldReference(), self.nominal_dt)
        self.commander = commander
        self._armed = trajectory is not None
        self.stats = LoopStats(self.nominal_dt)
        self.hover = hover_command(airframe)
        layout = controller.layout
        self._motor = layout["motor"]
        self.recorder = Recorder(airframe.n_rotors, layout["size"].start) if record else None
        self.t0: float | None = None  # simulated time of the flight's first state
        self.t_flight = 0.0  # flight time of the latest tick (simulated seconds since t0)
        self.wall_first: float | None = None  # perf_counter at the flight's first and latest tick
        self.wall_last: float | None = None
        self.t_last_control: float | None = None  # loop clock
        self.t_last_good: float | None = None
        self.last_good_state: VehicleState | None = None
        self.last_motors = np.zeros(airframe.n_rotors)
        self.failsafe = False
        self._unfinished: _TickRecord | None = None  # a deferred tick's bookkeeping (control(defer=True))

    def restart(self) -> None:
        """A new flight (the simulator restarted): fresh controller, reference time from the next state."""
        self.finish_tick()
        self.controller.reset()
        self.t0 = self.t_last_control = self.t_last_good = None
        self.t_flight = 0.0
        self.last_good_state = None
        self.last_motors = np.zeros(self.airframe.n_rotors)
        self.failsafe = False
        self.stats.restart_period()

    @property
    def armed(self) -> bool:
        """Motors on: the Commander's decision with the GCS link, else "a trajectory was given"."""
        return self.commander.armed if self.commander is not None else self._armed

    def _reference(self, t_rel: float, state: VehicleState) -> np.ndarray:
        if self.commander is not None:
            return self.commander.reference(t_rel, state)
        return self.references.at(t_rel)

    def real_time_factor(self) -> float | None:
        """Flight time over wall time between the first and the latest tick (None before two)."""
        if self.wall_first is None or self.wall_last is None or self.wall_last <= self.wall_first:
            return None
        return self.t_flight / (self.wall_last - self.wall_first)

    def _flight_time(self, t_sim: float, wall0: float) -> float:
        if self.t0 is None:
            self.t0, self.wall_first = t_sim, wall0
        self.wall_last = wall0
        self.t_flight = t_sim - self.t0
        return self.t_flight

    def control(self, t: float, state: VehicleState, compute_start: float | None = None,
                t_sim: float | None = None, defer: bool = False) -> TickResult:
        """One tick with a good state. t: loop clock (time steps, failsafe timing); t_sim: the
        simulated time the state stands for (reference and record; default t).

        With `defer` the tick's bookkeeping (the Commander's on_tick, the record, the loop
        statistics) waits for `finish_tick()`, so that a runner sends the answer first: in
        lockstep the simulator steps while this process does it."""
        self.finish_tick()
        wall0 = time.perf_counter() if compute_start is None else compute_start
        t_rel = self._flight_time(t if t_sim is None else t_sim, wall0)
        if self.t_last_control is None:
            dt = self.nominal_dt
        else:
            dt = min(t - self.t_last_control, MAX_DT_FACTOR * self.nominal_dt)
        ref = self._reference(t_rel, state)
        meas = _packed(state)
        ctl = self.controller
        status = ctl.update_array(meas, ref, dt) if dt > 0 else STATUS_BAD_STATE
        motors = ctl.out[self._motor].copy() if self.armed else np.zeros(self.airframe.n_rotors)
        self.t_last_control = t
        self.t_last_good = t
        self.last_good_state = state
        self.last_motors = motors
        self.failsafe = False
        self._unfinished = _TickRecord(t, t_rel, state, meas, ref, status, time.perf_counter() - wall0)
        if not defer:
            self.finish_tick()
        return TickResult(motors, status, False)

    def finish_tick(self) -> None:
        """The bookkeeping of the last `control` tick, if it is still to do (see `defer`)."""
        tick, self._unfinished = self._unfinished, None
        if tick is None:
            return
        out = self.controller.out  # still this tick's: the controller has not run since
        if self.commander is not None:
            self.commander.on_tick(tick.t_rel, tick.state, out, tick.status)
        if self.recorder is not None:
            self.recorder.add(tick.t_rel, tick.meas, tick.ref, out, tick.state.rotor_speeds, tick.state.landed,
                              tick.status)
        self.stats.tick(tick.t, tick.compute_s)

    def no_state(self, t: float, compute_start: float | None = None, t_sim: float | None = None) -> TickResult:
        """One tick without a good state (rejected or stale): the declared failsafe output."""
        self.finish_tick()
        wall0 = time.perf_counter() if compute_start is None else compute_start
        if not self.armed:
            motors = np.zeros(self.airframe.n_rotors)
        elif self.t_last_good is not None and t - self.t_last_good <= FAILSAFE_HOLD_S:
            motors = self.last_motors
        else:
            motors = self.hover
        self.failsafe = True
        if self.last_good_state is not None:  # a flight is under way: the tick counts in its time
            t_rel = self._flight_time(t if t_sim is None else t_sim, wall0)
            if self.recorder is not None:
                st = self.last_good_state
                out = self.controller.out.copy()
                out[self._motor] = motors
                ref = (self.commander.current_reference() if self.commander is not None
                       else self.references.at(t_rel))
                self.recorder.add(t_rel, _packed(st), ref, out, st.rotor_speeds, st.landed, STATUS_BAD_STATE)
        self.stats.tick(t, time.perf_counter() - wall0, failsafe=True)
        return TickResult(motors, STATUS_BAD_STATE, True)


def heartbeat(armed: bool) -> mavlink.MAVLink_heartbeat_message:
    """The autopilot's HEARTBEAT on the simulator link (MAV_TYPE_OCTOROTOR, component 1)."""
    base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
    return mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_OCTOROTOR, mavlink.MAV_AUTOPILOT_GENERIC, base, 0,
        mavlink.MAV_STATE_ACTIVE if armed else mavlink.MAV_STATE_STANDBY, 3)


class LinkRunner:
    """Wires a FlightLoop to the simulator link (both modes share connection handling)."""

    def __init__(self, loop: FlightLoop, port: MavlinkPort, decoder: StateDecoder,
                 duration_s: float | None = None, log: Callable[[str], None] = print,
                 connect_timeout_s: float | None = None, trim_streams: bool = True,
                 spin_s: float = 0.0, between_ticks: Callable[[], None] = lambda: None) -> None:
        self.loop = loop
        self.between_ticks = between_ticks
        self.trim_streams = trim_streams
        self.spin_s = spin_s
        self._streams_trimmed = False
        self.port = port
        self.decoder = decoder
        self.duration_s = duration_s
        self.log = log
        self.connect_timeout_s = connect_timeout_s
        self.running = True
        self.finished = False
        self.unreachable = False  # gave up connecting (connect_timeout_s passed)
        self._next_heartbeat = 0.0
        self._generation = -1
        self._last_answer: tuple[int, mavlink.MAVLink_hil_actuator_controls_message] | None = None

    def stop(self, *_: object) -> None:
        self.running = False

    def run(self) -> None:
        """Fly until stopped, the duration is flown or the simulator is gone (each mode its own)."""
        raise NotImplementedError

    def _connect(self) -> bool:
        """(Re)connect a TCP client, retrying until the simulator is up; HEARTBEAT first."""
        link = self.port.link
        if isinstance(link, TcpClientLink) and not link.connected:
            self.log(f"connecting to {link.describe()} ...")
            deadline = None if self.connect_timeout_s is None else time.monotonic() + self.connect_timeout_s
            while self.running:
                slice_s = 0.5 if deadline is None else min(0.5, deadline - time.monotonic())
                if slice_s <= 0:
                    self.unreachable = True
                    return False
                if link.connect(timeout_s=slice_s):
                    break
                self.between_ticks()  # the GCS link stays alive (heartbeat, parameters) meanwhile
            if not link.connected:
                return False
        if link.generation != self._generation:
            if self._generation != -1:
                self.log(f"reconnected to {link.describe()}")
            else:
                self.log(f"connected to {link.describe()}")
            self._generation = link.generation
            self.decoder.reset_time()
            self._last_answer = None
            self._streams_trimmed = False
            self.loop.stats.restart_period()
            self._next_heartbeat = 0.0
        self._heartbeat(time.monotonic())
        return True

    def _heartbeat(self, now: float) -> None:
        if now >= self._next_heartbeat:
            self.port.send(heartbeat(self.loop.armed))
            self._next_heartbeat = now + HEARTBEAT_PERIOD_S

    def _trim_streams(self, sample: StateSample) -> None:
        """Once ODOMETRY is seen, ask the simulator to stop what this autopilot never reads.

        SET_MESSAGE_INTERVAL (COMMAND_LONG 511, interval -1 = off) for HIL_SENSOR and
        HIL_STATE_QUATERNION: the ABSMC flies on ODOMETRY and has no estimator for raw
        sensors, and decoding them would cost a third of the exchange. Only after an
        ODOMETRY has arrived, so that a plant speaking only HIL_STATE_QUATERNION keeps it.
        """
        if not self.trim_streams or self._streams_trimmed or sample.source != "ODOMETRY":
            return
        self._streams_trimmed = True
        self.port.send(*(mavlink.MAVLink_command_long_message(
            SIM_SYSID, SIM_COMPID, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, float(msg_id), -1.0,
            0.0, 0.0, 0.0, 0.0, 0.0) for msg_id in UNUSED_STREAMS))

    def _done(self, t_rel: float) -> bool:
        return self.duration_s is not None and t_rel >= self.duration_s - 1e-9


class LockstepRunner(LinkRunner):
    """Answer every state message at once; simulated time is the loop's clock."""

    def run(self) -> None:
        while self.running and not self.finished:
            if not self._connect():
                return
            msgs = self.port.receive(0.1, self.spin_s)
            self._heartbeat(time.monotonic())
            for msg in msgs:
                wall0 = time.perf_counter()
                sample = self.decoder.handle(msg)
                if sample is not None:
                    self._on_sample(sample, wall0)
                if self.finished:
                    break
            self.between_ticks()  # the answers are out: the simulator steps while the GCS link works

    def _on_sample(self, sample: StateSample, wall0: float) -> None:
        loop = self.loop
        t = sample.time_usec / 1e6
        if sample.rejected == "stale":  # an old step: answered already, or never to be
            loop.stats.state_rejected()
            return
        if sample.rejected is not None:  # answer it, or the simulator waits: failsafe output
            loop.stats.state_rejected()
            self._answer(sample.time_usec, loop.no_state(t, wall0))
            return
        if sample.duplicate:  # the simulator resent a step: repeat the answer, do not re-run
            if self._last_answer is not None and self._last_answer[0] == sample.time_usec:
                self.port.send(self._last_answer[1])
            return
        missing = 0
        if loop.t_last_control is not None:
            if t < loop.t_last_control:  # the simulator restarted its clock (a new flight)
                loop.restart()
            else:
                missing = max(0, int(round((t - loop.t_last_control) / loop.nominal_dt)) - 1)
        loop.stats.state_received(missing)
        assert sample.state is not None
        result = loop.control(t, sample.state, wall0, defer=True)
        self._answer(sample.time_usec, result)
        loop.finish_tick()  # the simulator is stepping meanwhile
        self._trim_streams(sample)
        if self._done(loop.t_flight):
            self.finished = True

    def _answer(self, time_usec: int, result: TickResult) -> None:
        msg = actuator_controls(time_usec, result.motors, self.loop.armed, lockstep=True)
        self._last_answer = (time_usec, msg)
        self.port.send(msg)


class DeadlineScheduler:
    """Fixed-period ticks on time.monotonic: wait in `idle(timeout)` until near the deadline, then spin."""

    def __init__(self, period_s: float, spin_s: float = 0.0004,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.period_s = period_s
        self.spin_s = spin_s
        self.clock = clock
        self.deadline: float | None = None

    def wait(self, idle: Callable[[float], None]) -> tuple[float, int]:
        """Block until the next deadline; returns (tick start time, ticks skipped because late)."""
        now = self.clock()
        if self.deadline is None:
            self.deadline = now
        skipped = 0
        if now > self.deadline + self.period_s:  # late by more than a period: skip, do not burst
            skipped = int((now - self.deadline) / self.period_s)
            self.deadline += skipped * self.period_s
        idle(0.0)  # always take in what has arrived, even when the tick is already late
        while True:
            remaining = self.deadline - self.clock()
            if remaining <= 0:
                break
            if remaining > self.spin_s:
                idle(remaining - self.spin_s)
        start = self.clock()
        self.deadline += self.period_s
        return start, skipped


class RealtimeRunner(LinkRunner):
    """Control at the fixed rate on the monotonic clock with the latest good state.

    The loop clock is monotonic time times `speed` (the simulator's --speed).
    """

    def __init__(self, *args, speed: float = 1.0, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.speed = speed
        self.scheduler = DeadlineScheduler(self.loop.nominal_dt / speed)
        self._latest: StateSample | None = None
        self._latest_at = -math.inf
        self._bad = False  # the newest state message was rejected
        self._t_sim = -math.inf
        self._prev_time_usec: int | None = None
        self.state_period_us: int | None = None  # the smallest time_usec step seen

    def _absorb(self, timeout_s: float) -> None:
        for msg in self.port.receive(timeout_s):
            sample = self.decoder.handle(msg)
            if sample is None or sample.duplicate:
                continue
            if sample.rejected is not None:
                self.loop.stats.state_rejected()
                self._bad = sample.rejected != "stale" or self._bad
                continue
            self.loop.stats.state_received(self._missing_before(sample.time_usec))
            self._trim_streams(sample)
            self._latest, self._latest_at = sample, time.monotonic()
            self._bad = False

    def _missing_before(self, time_usec: int) -> int:
        """States the simulator sent between the previous good one and this one (never seen)."""
        prev, self._prev_time_usec = self._prev_time_usec, time_usec
        step = time_usec - prev if prev is not None else 0
        if step <= 0:
            return 0
        if self.state_period_us is None or step < self.state_period_us:
            self.state_period_us = step
        return max(0, int(round(step / self.state_period_us)) - 1)

    def _late(self, tick: float) -> bool:
        """The newest state is older than one state period plus one control period (wall time)."""
        period_s = (self.state_period_us or 0) * 1e-6 / self.speed
        return tick - self._latest_at > period_s + self.scheduler.period_s

    def run(self) -> None:
        loop = self.loop
        start: float | None = None
        while self.running and not self.finished:
            if not self._connect():
                return
            tick, skipped = self.scheduler.wait(self._absorb)
            if skipped:
                loop.stats.overrun(skipped)
            self._heartbeat(tick)
            latest = self._latest
            if latest is None:  # nothing to act on yet: no answer before the first state
                self.between_ticks()
                continue
            wall0 = time.perf_counter()
            if start is None:
                start = tick
            t = (tick - start) * self.speed
            # The flight follows simulated time: the state's, extrapolated by its age up to one
            # period, never backwards. A simulator that lags or stalls (or a stall of this machine)
            # then holds the reference back instead of leaving it running ahead of the vehicle.
            age = min(tick - self._latest_at, self.loop.nominal_dt / self.speed)
            t_sim = max(latest.time_usec / 1e6 + age * self.speed, self._t_sim)
            self._t_sim = t_sim
            if self._late(tick):
                loop.stats.state_late()
            if self._bad or tick - self._latest_at > STALE_AFTER_S:  # wall-clock staleness
                result = loop.no_state(t, wall0, t_sim)
            else:
                assert latest.state is not None
                result = loop.control(t, latest.state, wall0, t_sim, defer=True)
            self.port.send(actuator_controls(latest.time_usec, result.motors, loop.armed, lockstep=False))
            loop.finish_tick()
            self.between_ticks()  # in the slack before the next deadline
            if self._done(loop.t_flight):
                self.finished = True
