"""Statistics of the fixed-rate control loop: period, compute time, overruns, state freshness.

Kept by the autopilot's loop, printed on exit (and on SIGUSR1), and available as a dict
for the GCS link. Periods are measured on whichever clock drives the loop: simulated time
in lockstep (so the period error shows a simulator's uneven steps), the monotonic clock in
real time (so it shows scheduling jitter).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


class RowBuffer:
    """A growable float64 table (amortised O(1) appends, one array: no per-row Python objects
    for the garbage collector to walk during a flight)."""

    def __init__(self, width: int, capacity: int = 4096) -> None:
        self._data = np.empty((capacity, width))
        self._n = 0

    def next_row(self) -> np.ndarray:
        """A view of the next row, to be filled in by the caller."""
        if self._n == len(self._data):
            grown = np.empty((2 * len(self._data), self._data.shape[1]))
            grown[:self._n] = self._data
            self._data = grown
        row = self._data[self._n]
        self._n += 1
        return row

    @property
    def values(self) -> np.ndarray:
        return self._data[:self._n]

    def __len__(self) -> int:
        return self._n


class _Series(RowBuffer):
    """A growable float64 vector."""

    def __init__(self) -> None:
        super().__init__(1)

    def append(self, value: float) -> None:
        self.next_row()[0] = value

    @property
    def values(self) -> np.ndarray:
        return self._data[:self._n, 0]


@dataclass
class LoopSummary:
    """Loop statistics; times in milliseconds."""

    ticks: int
    nominal_period_ms: float
    period_mean_ms: float
    period_error_p99_ms: float
    period_error_max_ms: float
    compute_mean_ms: float
    compute_p99_ms: float
    compute_max_ms: float
    overruns: int
    states_received: int
    states_missing: int
    states_late: int
    states_rejected: int
    failsafe_ticks: int

    def format(self) -> str:
        return (f"loop: {self.ticks} ticks, period mean {self.period_mean_ms:.4f} ms "
                f"(nominal {self.nominal_period_ms:.4f}), error p99 {self.period_error_p99_ms:.4f} ms "
                f"max {self.period_error_max_ms:.4f} ms; compute mean {self.compute_mean_ms:.4f} ms "
                f"p99 {self.compute_p99_ms:.4f} max {self.compute_max_ms:.4f}; overruns {self.overruns}; "
                f"state: {self.states_received} received, {self.states_missing} missing, "
                f"{self.states_late} late, {self.states_rejected} rejected; "
                f"failsafe ticks {self.failsafe_ticks}")


class LoopStats:
    """Accumulates one record per control tick."""

    def __init__(self, nominal_period_s: float) -> None:
        self.nominal_period_s = nominal_period_s
        self._periods = _Series()
        self._compute = _Series()
        self._last_tick: float | None = None
        self.overruns = 0
        self.states_received = 0
        self.states_missing = 0
        self.states_late = 0
        self.states_rejected = 0
        self.failsafe_ticks = 0

    def tick(self, t_s: float, compute_s: float, failsafe: bool = False) -> None:
        """Record a tick that started at `t_s` (loop clock) and computed for `compute_s` (wall)."""
        if self._last_tick is not None:
            self._periods.append(t_s - self._last_tick)
        self._last_tick = t_s
        self._compute.append(compute_s)
        if compute_s > self.nominal_period_s:
            self.overruns += 1
        if failsafe:
            self.failsafe_ticks += 1

    def overrun(self, n: int = 1) -> None:
        """Count ticks that could not start on time (the scheduler skipped them)."""
        self.overruns += n

    def restart_period(self) -> None:
        """Forget the last tick time (after a reconnect, so the gap is not counted as a period)."""
        self._last_tick = None

    def state_received(self, missing: int = 0) -> None:
        """A good state arrived, `missing` expected steps after the previous one (lockstep gaps)."""
        self.states_received += 1
        self.states_missing += missing

    def state_rejected(self) -> None:
        """A state message was rejected (non-finite, implausible, unknown frame, stale)."""
        self.states_rejected += 1

    def state_late(self) -> None:
        """A real-time tick found no state newer than the previous tick's."""
        self.states_late += 1

    def recent_p99_ms(self, window: int) -> tuple[float, float]:
        """(period error p99, compute time p99) in ms over the last `window` ticks: O(window),
        so the GCS link can report it every second of a long flight."""
        p = self._periods.values[-window:]
        c = self._compute.values[-window:]
        err = float(np.percentile(np.abs(p - self.nominal_period_s), 99)) if len(p) else 0.0
        return err * 1e3, (float(np.percentile(c, 99)) * 1e3 if len(c) else 0.0)

    def summary(self) -> LoopSummary:
        p = self._periods.values
        c = self._compute.values
        err = np.abs(p - self.nominal_period_s) if len(p) else np.zeros(1)

        def ms(x: float) -> float:
            return float(x) * 1e3

        return LoopSummary(
            ticks=len(self._compute),
            nominal_period_ms=ms(self.nominal_period_s),
            period_mean_ms=ms(p.mean()) if len(p) else 0.0,
            period_error_p99_ms=ms(np.percentile(err, 99)),
            period_error_max_ms=ms(err.max()),
            compute_mean_ms=ms(c.mean()) if len(c) else 0.0,
            compute_p99_ms=ms(np.percentile(c, 99)) if len(c) else 0.0,
            compute_max_ms=ms(c.max()) if len(c) else 0.0,
            overruns=self.overruns,
            states_received=self.states_received,
            states_missing=self.states_missing,
            states_late=self.states_late,
            states_rejected=self.states_rejected,
            failsafe_ticks=self.failsafe_ticks,
        )
