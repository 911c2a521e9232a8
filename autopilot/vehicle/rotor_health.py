"""Rotor fault detection and isolation from ESC telemetry: commanded against reported rotor speed.

A pure state machine over arrays (no sockets, no clocks): `RotorHealthMonitor.update` takes
the time, the rotor speeds commanded from then on and, when fresh ESC telemetry came with
that time, the reported speeds; it returns the rotors whose health changed. Design, formulas
and thresholds: docs/DESIGN.md §11.2.

The expected speed of a healthy motor is its commanded speed through the airframe's
first-order lag, dω/dt = (ω_c − ω)/τ (docs/DESIGN.md §10.4), integrated exactly over the
held command. The autopilot does not know whether the motors lag (the realistic profile) or
not (the ideal one), so the residual is the distance to the nearer of the two models: the
lagged one and the command itself. A rotor whose residual stays beyond RESIDUAL_FRACTION of
ω_max for HOLD_S is failed and classified (`off`, `stuck`, `slow`, else `mismatch`); it
recovers when the residual stays below CLEAR_FRACTION of ω_max for RECOVER_S while it is
commanded above the failure threshold (a rotor the reallocation has stopped stays failed).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from octo_core.airframe import Airframe
from octo_core.jit import kernel
from octo_core.motor_law import LAW_LINEAR_SPEED, LAW_LINEAR_THRUST, command_speeds

RESIDUAL_FRACTION = 0.05  # a failure residual, of ω_max
CLEAR_FRACTION = 0.025  # a healthy residual (hysteresis), of ω_max
HOLD_S = 0.030  # the residual stays beyond the threshold this long: failed
RECOVER_S = 0.5  # and below the clear threshold this long: healthy again
STALE_S = 0.1  # no ESC telemetry for this long: health unknown
OFF_FRACTION = 0.3  # `off`: the reported speed is below this fraction of the expected one
STUCK_TOLERANCE_RAD_S = 2.0  # `stuck`: the reported speed moves less than this while failing
SLOW_FACTOR = 2.0  # `slow`: the estimated time constant exceeds the airframe's times this

HEALTHY = ""
FAULT_KINDS = ("off", "stuck", "slow", "mismatch")
FLUSH_EVERY = 64  # commands buffered at most between two integrations of the lag


@dataclass(frozen=True)
class RotorHealth:
    """Per-rotor health at time t: the fault kind (HEALTHY "" when none) and whether it is known."""

    t: float
    known: bool  # fresh ESC telemetry (within STALE_S): False means health unknown
    kinds: tuple[str, ...]
    tau_estimate_s: tuple[float, ...]  # the lag estimated while a rotor fails (nan otherwise)

    def failed(self) -> dict[int, str]:
        """Failed rotors, 1-based, with their kind."""
        return {i + 1: k for i, k in enumerate(self.kinds) if k != HEALTHY}


@kernel
def integrate_commands(lagged: np.ndarray, held: np.ndarray, integral: np.ndarray, times: np.ndarray,
                       commands: np.ndarray, count: int, t: float, tau: float, law: float, wmin: float,
                       wmax: float) -> None:
    """The expected speeds at t, in place, from the `count` commands held from times[j] on (a NaN
    row: motors stopped): per held segment the exact first-order lag (docs/DESIGN.md §10.4)
    ω ← ω_c + (ω − ω_c) e^(−dt/τ) (ω = ω_c for τ = 0), and ∫ ω_c dt; `held` ends as the last
    segment's commanded speed (the lag-free model)."""
    for j in range(count):
        if math.isnan(commands[j, 0]):
            held[:] = 0.0
        else:
            command_speeds(commands[j], law, wmin, wmax, held)
        dt = (times[j + 1] if j + 1 < count else t) - times[j]
        decay = math.exp(-dt / tau) if tau > 0.0 else 0.0
        for i in range(lagged.shape[0]):
            lagged[i] = held[i] + (lagged[i] - held[i]) * decay
            integral[i] += held[i] * dt


@kernel
def largest_residual(lagged: np.ndarray, held: np.ndarray, reported: np.ndarray) -> float:
    """max over rotors of the distance from the report to the nearer model (lagged or lag-free);
    inf when a report is not finite."""
    worst = 0.0
    for i in range(reported.shape[0]):
        r = reported[i]
        if not math.isfinite(r):
            return math.inf
        worst = max(worst, min(abs(lagged[i] - r), abs(held[i] - r)))
    return worst


class RotorHealthMonitor:
    """Detects and isolates `off`, `stuck` and `slow` rotors from commanded and reported speeds."""

    def __init__(self, airframe: Airframe) -> None:
        self.n = airframe.n_rotors
        self.omega_min = airframe.omega_min
        self.omega_max = airframe.omega_max
        self.tau = airframe.motor_time_constant_s
        self._law = LAW_LINEAR_THRUST if airframe.command_law == "linear_thrust" else LAW_LINEAR_SPEED
        self.threshold = RESIDUAL_FRACTION * airframe.omega_max
        self.clear_threshold = CLEAR_FRACTION * airframe.omega_max
        self.kinds: list[str] = []
        self.reset()

    def reset(self) -> list[tuple[int, str]]:
        """Forget everything (a new flight, a new simulator clock); returns the failed rotors it
        forgot as changes to HEALTHY, so that the caller's view (and allocation) starts over too."""
        n = self.n
        forgotten = [(i + 1, HEALTHY) for i, kind in enumerate(self.kinds) if kind != HEALTHY]
        self.t_model: float | None = None  # the time of `lagged` and `held`
        self._times = np.zeros(FLUSH_EVERY)  # the commands held since t_model, and from when
        self._commands = np.zeros((FLUSH_EVERY, n))
        self._count = 0
        self._watching = False  # some rotor is failed, failing or recovering: bookkeeping runs
        self.held = np.zeros(n)  # the commanded speed in force just before t_model (the lag-free model)
        self.lagged = np.zeros(n)  # the expected speed through the motor lag
        self.command_integral = np.zeros(n)  # ∫ ω_c dt, for the lag estimate
        self.t_report: float | None = None
        self.reported = np.zeros(n)
        self._integral_at_report = np.zeros(n)
        self.kinds = [HEALTHY] * n
        self.failing_since = np.full(n, math.nan)
        self.clear_since = np.full(n, math.nan)
        self._stuck_reference = np.zeros(n)
        self._spread = np.zeros(n)
        self._sxx = np.zeros(n)
        self._sxy = np.zeros(n)
        self.tau_estimate = np.full(n, math.nan)
        return forgotten

    def health(self, t: float) -> RotorHealth:
        known = self.t_report is not None and t - self.t_report <= STALE_S
        return RotorHealth(t, known, tuple(self.kinds), tuple(float(v) for v in self.tau_estimate))

    def update(self, t: float, commanded: np.ndarray | None, reported: np.ndarray | None = None
               ) -> list[tuple[int, str]]:
        """Advance to t; compare `reported` (ESC speeds at t, rad/s; None: no fresh telemetry)
        with the expected speeds; then hold `commanded` from t on: the normalised motor commands
        u sent (the airframe's command law gives their speeds), None while the motors are stopped
        (disarmed). Returns the changes: (rotor, 1-based; kind, HEALTHY on recovery).

        Cheap between reports: the commands are buffered, and one compiled call
        (`integrate_commands`) integrates the lag over them when a report comes (or the buffer is full)."""
        changes: list[tuple[int, str]] = []
        if self.t_model is not None and t < (self._times[self._count - 1] if self._count else self.t_model):
            changes = self.reset()  # the clock went back: a new flight
        if self.t_model is None:
            self.t_model = t
        elif reported is not None or self._count == FLUSH_EVERY:
            integrate_commands(self.lagged, self.held, self.command_integral, self._times, self._commands,
                               self._count, t, self.tau, self._law, self.omega_min, self.omega_max)
            self.t_model, self._count = t, 0
        if reported is not None and len(reported) == self.n:
            changes = self._observe(t, np.asarray(reported, dtype=float))
        elif self.t_report is not None and t - self.t_report > STALE_S and self._watching:
            self.failing_since[:] = math.nan  # unknown, not failed: start over on fresh data
            self.clear_since[:] = math.nan
            self._watching = any(kind != HEALTHY for kind in self.kinds)
        self._times[self._count] = t
        self._commands[self._count] = math.nan if commanded is None else commanded
        self._count += 1
        return changes

    def hold(self, times: np.ndarray, commands: np.ndarray) -> None:
        """`update(t, u)` without a report for each row at once: the commands (rows) held from their
        times on, for a caller that has them as a block (the in-process runners, between ESC reports)."""
        for start in range(0, len(times), FLUSH_EVERY):
            t_block, u_block = times[start:start + FLUSH_EVERY], commands[start:start + FLUSH_EVERY]
            if self.t_model is None or self._count + len(t_block) > FLUSH_EVERY or \
                    t_block[0] < (self._times[self._count - 1] if self._count else self.t_model):
                for t, u in zip(t_block, u_block):  # the general path: a flush, a reset or the first call
                    self.update(float(t), u)
                continue
            end = self._count + len(t_block)
            self._times[self._count:end] = t_block
            self._commands[self._count:end] = u_block
            self._count = end

    def _observe(self, t: float, reported: np.ndarray) -> list[tuple[int, str]]:
        worst = largest_residual(self.lagged, self.held, reported)
        if worst == math.inf:
            return []  # not a usable report
        if self.t_report is None or t - self.t_report > STALE_S:
            # First telemetry, or back after a gap: the motors' state is what they report.
            self.lagged = reported.copy()
            self._take_report(t, reported)
            return []
        if not self._watching and worst <= self.threshold:
            self._take_report(t, reported)  # the usual report: every rotor healthy and within bounds
            return []
        residual = np.minimum(np.abs(self.lagged - reported), np.abs(self.held - reported))
        dt = t - self.t_report
        # The lag estimate: Δω = (1/τ) ∫(ω_c − ω) dt over the interval, ω linear between reports.
        gap = (self.command_integral - self._integral_at_report) - 0.5 * (reported + self.reported) * dt
        step = reported - self.reported
        changes: list[tuple[int, str]] = []
        for i in range(self.n):
            if residual[i] > self.threshold:
                self.clear_since[i] = math.nan
                if math.isnan(self.failing_since[i]):
                    self.failing_since[i] = t
                    self._stuck_reference[i] = self.reported[i]
                    self._spread[i] = self._sxx[i] = self._sxy[i] = 0.0
                self._spread[i] = max(self._spread[i], abs(reported[i] - self._stuck_reference[i]))
                self._sxx[i] += gap[i] * gap[i]
                self._sxy[i] += gap[i] * step[i]
                if self._sxy[i] > 0.0:
                    self.tau_estimate[i] = self._sxx[i] / self._sxy[i]
                if self.kinds[i] == HEALTHY and t - self.failing_since[i] >= HOLD_S - 1e-9:
                    self.kinds[i] = self._classify(i, reported[i])
                    changes.append((i + 1, self.kinds[i]))
                continue
            self.failing_since[i] = math.nan
            if self.kinds[i] == HEALTHY:
                self.tau_estimate[i] = math.nan
                continue
            if residual[i] >= self.clear_threshold or self.held[i] < self.threshold:
                self.clear_since[i] = math.nan  # not healthy, or not exercised: a rotor the
                # reallocation stopped (docs/DESIGN.md §11.4) gives no evidence of recovery
            elif math.isnan(self.clear_since[i]):
                self.clear_since[i] = t
            elif t - self.clear_since[i] >= RECOVER_S - 1e-9:
                self.kinds[i] = HEALTHY
                self.clear_since[i] = self.tau_estimate[i] = math.nan
                changes.append((i + 1, HEALTHY))
        self._take_report(t, reported)
        self._watching = (any(kind != HEALTHY for kind in self.kinds) or not np.isnan(self.failing_since).all()
                          or not np.isnan(self.clear_since).all())
        return changes

    def _take_report(self, t: float, reported: np.ndarray) -> None:
        self.t_report = t
        self.reported = reported
        self._integral_at_report = self.command_integral.copy()

    def _classify(self, i: int, reported: float) -> str:
        """The kind of a rotor that has failed: its signature over the failing window."""
        expected = max(self.lagged[i], self.held[i])
        if reported < OFF_FRACTION * expected:
            return "off"
        if self._spread[i] <= STUCK_TOLERANCE_RAD_S:
            return "stuck"
        if self.tau_estimate[i] > SLOW_FACTOR * self.tau:
            return "slow"
        return "mismatch"
