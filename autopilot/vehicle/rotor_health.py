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

RESIDUAL_FRACTION = 0.05  # a failure residual, of ω_max
CLEAR_FRACTION = 0.025  # a healthy residual (hysteresis), of ω_max
HOLD_S = 0.030  # the residual stays beyond the threshold this long: failed
RECOVER_S = 0.5  # and below the clear threshold this long: healthy again
STALE_S = 0.1  # no ESC telemetry for this long: health unknown
OFF_FRACTION = 0.3  # `off`: the reported speed is below this fraction of the expected one
STUCK_TOLERANCE_RAD_S = 2.0  # `stuck`: the reported speed moves less than this while failing
SLOW_FACTOR = 2.0  # `slow`: the estimated time constant exceeds the airframe's times this
FLUSH_EVERY = 64  # commands queued at most between two integrations of the lag

HEALTHY = ""
FAULT_KINDS = ("off", "stuck", "slow", "mismatch")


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


class RotorHealthMonitor:
    """Detects and isolates `off`, `stuck` and `slow` rotors from commanded and reported speeds."""

    def __init__(self, airframe: Airframe) -> None:
        self._airframe = airframe
        self.n = airframe.n_rotors
        self.omega_min = airframe.omega_min
        self.omega_max = airframe.omega_max
        self.tau = airframe.motor_time_constant_s
        self.threshold = RESIDUAL_FRACTION * airframe.omega_max
        self.clear_threshold = CLEAR_FRACTION * airframe.omega_max
        self.kinds: list[str] = []
        self.reset()

    def reset(self) -> list[tuple[int, str]]:
        """Forget everything (a new flight, a new simulator clock); returns the failed rotors it
        forgot as changes to HEALTHY, so that the caller's view (and allocation) starts over too."""
        n = self.n
        forgotten = [(i + 1, HEALTHY) for i, kind in enumerate(self.kinds) if kind != HEALTHY]
        self.t_model: float | None = None  # the time of `lagged`; commands queued from it on
        self._queue_t: list[float] = []
        self._queue_u: list[np.ndarray | None] = []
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

        Cheap between reports: the commands are queued and the lag is integrated over them
        when a report comes (or the queue is long)."""
        changes: list[tuple[int, str]] = []
        if self.t_model is not None and t < self._queue_t[-1]:
            changes = self.reset()  # the clock went back: a new flight
        if self.t_model is None:
            self.t_model = t
        elif reported is not None or len(self._queue_t) >= FLUSH_EVERY:
            self._advance(t)
        if reported is not None and len(reported) == self.n and np.all(np.isfinite(reported)):
            changes = self._observe(t, np.asarray(reported, dtype=float))
        elif self.t_report is not None and t - self.t_report > STALE_S:
            self.failing_since[:] = math.nan  # unknown, not failed: start over on fresh data
            self.clear_since[:] = math.nan
        self._queue_t.append(t)
        self._queue_u.append(commanded)
        return changes

    def _advance(self, t: float) -> None:
        """The exact first-order lag over the queued held commands, from t_model to t
        (docs/DESIGN.md §10.4): ω(t) = ω(t₀) e^{−(t−t₀)/τ} + Σ_j ω_j (e^{−(t−t_{j+1})/τ} − e^{−(t−t_j)/τ})."""
        stopped = [u is None for u in self._queue_u]
        commands = np.array([np.zeros(self.n) if u is None else u for u in self._queue_u], dtype=float)
        speeds = self.speed_of(commands)  # one vectorised call for the whole queue
        speeds[stopped] = 0.0
        starts = np.array(self._queue_t)
        ends = np.append(starts[1:], t)
        if self.tau > 0:
            weights = np.exp(-(t - ends) / self.tau) - np.exp(-(t - starts) / self.tau)
            self.lagged = self.lagged * math.exp(-(t - starts[0]) / self.tau) + weights @ speeds
        else:
            self.lagged = speeds[-1].copy()
        self.command_integral += (ends - starts) @ speeds
        self.held = speeds[-1]
        self.t_model = t
        self._queue_t.clear()
        self._queue_u.clear()

    def speed_of(self, u: np.ndarray) -> np.ndarray:
        """The commanded speed of motor commands u (the airframe's command law)."""
        return self._airframe.speed_from_motor_command(np.asarray(u, dtype=float))

    def _observe(self, t: float, reported: np.ndarray) -> list[tuple[int, str]]:
        if self.t_report is None or t - self.t_report > STALE_S:
            # First telemetry, or back after a gap: the motors' state is what they report.
            self.lagged = reported.copy()
            self._take_report(t, reported)
            return []
        residual = np.minimum(np.abs(self.lagged - reported), np.abs(self.held - reported))
        dt = t - self.t_report
        # The lag estimate: Δω = (1/τ) ∫(ω_c − ω) dt over the interval, ω linear between reports.
        gap = (self.command_integral - self._integral_at_report) - 0.5 * (reported + self.reported) * dt
        step = reported - self.reported
        changes: list[tuple[int, str]] = []
        if not self._watching and not (residual > self.threshold).any():
            self._take_report(t, reported)  # the usual report: every rotor healthy and within bounds
            return changes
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
        return changes

    @property
    def _watching(self) -> bool:
        """Some rotor is failed, failing or recovering: the per-rotor bookkeeping must run."""
        return (any(kind != HEALTHY for kind in self.kinds) or not np.isnan(self.failing_since).all()
                or not np.isnan(self.clear_since).all())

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
