"""Statistics of the fixed-rate control loop: period, compute time, overruns, state freshness.

Kept by the autopilot's loop, printed on exit (and on SIGUSR1), and available as a dict
for the GCS link. Periods are measured on whichever clock drives the loop: simulated time
in lockstep (so the period error shows a simulator's uneven steps), the monotonic clock in
real time (so it shows scheduling jitter).

Memory is fixed however long the process runs: whole-run figures are exact counts, sums and
maxima plus LogHistogram quantiles; the recent window is a ring of RECENT_WINDOW_TICKS ticks.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

RECENT_WINDOW_TICKS = 5000  # ticks of the recent p99 figures (the GCS link's loop timing)
HIST_LO = 1e-9  # s: LogHistogram's smallest resolved value (below: one bin)
HIST_HI = 1e3  # s: and its largest (from here up: one bin)
HIST_RELATIVE_ERROR = 0.005  # of a whole-run quantile: 0.5 %, so 2,766 bins per histogram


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


class LogHistogram:
    """Streaming quantiles of non-negative values in fixed memory: counts in log-spaced bins.

    A bin covers [lo g^(i-1), lo g^i) with g = (1 + a) / (1 - a) and stands for the value
    2 lo g^i / (1 + g), so a quantile is within relative error `a` of the sample of rank
    floor(q (n - 1)) (numpy's percentile with method="lower"). Values below `lo` share one
    bin and values from `hi` up another, reported as the smallest and largest value seen
    (count, sum, min and max are exact).
    """

    def __init__(self, lo: float = HIST_LO, hi: float = HIST_HI, relative_error: float = HIST_RELATIVE_ERROR) -> None:
        self.lo = lo
        self.hi = hi
        self.relative_error = relative_error
        self._gamma = (1.0 + relative_error) / (1.0 - relative_error)
        self._inv_lo = 1.0 / lo
        self._inv_log_gamma = 1.0 / math.log(self._gamma)
        self._top = math.ceil(math.log(hi / lo) * self._inv_log_gamma) + 1  # the bin of values >= hi
        self._bins = [0] * (self._top + 1)
        self.count = 0
        self.total = 0.0
        self.min = math.inf
        self.max = -math.inf

    def add(self, x: float) -> None:
        """Count one value (plain Python on scalars: this runs twice per control tick)."""
        self.count += 1
        self.total += x
        if x < self.min:
            self.min = x
        if x > self.max:
            self.max = x
        if x < self.lo:
            self._bins[0] += 1
        elif x < self.hi:
            self._bins[min(self._top - 1, 1 + int(math.log(x * self._inv_lo) * self._inv_log_gamma))] += 1
        else:  # and NaN: counted, never an exception in the control loop
            self._bins[self._top] += 1

    @property
    def mean(self) -> float:
        return self.total / self.count if self.count else 0.0

    def quantile(self, q: float) -> float:
        """The q-quantile (0 <= q <= 1); 0.0 before any value."""
        if not self.count:
            return 0.0
        rank = math.floor(q * (self.count - 1))
        i = int(np.searchsorted(np.cumsum(self._bins), rank, side="right"))
        if i == 0:
            return self.min
        if i == self._top:
            return self.max
        value = 2.0 * self.lo * self._gamma ** i / (1.0 + self._gamma)
        return min(max(value, self.min), self.max)


class _Ring:
    """The last `size` values of a series, in fixed memory (in no particular order)."""

    def __init__(self, size: int) -> None:
        self._data: list[float] = []
        self._size = size
        self._next = 0  # where the next value goes once full

    def append(self, value: float) -> None:
        if len(self._data) < self._size:
            self._data.append(value)
            return
        self._data[self._next] = value
        self._next = self._next + 1 if self._next + 1 < self._size else 0

    @property
    def values(self) -> np.ndarray:
        return np.asarray(self._data)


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
    """Accumulates one record per control tick, in memory that does not grow with the ticks."""

    def __init__(self, nominal_period_s: float, recent_window: int = RECENT_WINDOW_TICKS) -> None:
        self.nominal_period_s = nominal_period_s
        self._periods = LogHistogram()  # the period's error |period - nominal| ...
        self._period_sum = 0.0  # ... and the periods' sum, for their mean
        self._compute = LogHistogram()
        self._recent_periods = _Ring(recent_window)
        self._recent_compute = _Ring(recent_window)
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
            period = t_s - self._last_tick
            self._period_sum += period
            self._periods.add(abs(period - self.nominal_period_s))
            self._recent_periods.append(period)
        self._last_tick = t_s
        self._compute.add(compute_s)
        self._recent_compute.append(compute_s)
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

    def recent_p99_ms(self) -> tuple[float, float]:
        """(period error p99, compute time p99) in ms over the last `recent_window` ticks, exact:
        O(window), so the GCS link can report it every second of a long flight."""
        p = self._recent_periods.values
        c = self._recent_compute.values
        err = float(np.percentile(np.abs(p - self.nominal_period_s), 99)) if len(p) else 0.0
        return err * 1e3, (float(np.percentile(c, 99)) * 1e3 if len(c) else 0.0)

    def summary(self) -> LoopSummary:
        """Whole-run figures: counts, means and maxima exact, p99 within HIST_RELATIVE_ERROR."""
        p, c = self._periods, self._compute

        def ms(x: float) -> float:
            return float(x) * 1e3

        return LoopSummary(
            ticks=c.count,
            nominal_period_ms=ms(self.nominal_period_s),
            period_mean_ms=ms(self._period_sum / p.count) if p.count else 0.0,
            period_error_p99_ms=ms(p.quantile(0.99)),
            period_error_max_ms=ms(p.max) if p.count else 0.0,
            compute_mean_ms=ms(c.mean),
            compute_p99_ms=ms(c.quantile(0.99)),
            compute_max_ms=ms(c.max) if c.count else 0.0,
            overruns=self.overruns,
            states_received=self.states_received,
            states_missing=self.states_missing,
            states_late=self.states_late,
            states_rejected=self.states_rejected,
            failsafe_ticks=self.failsafe_ticks,
        )
