"""Lockstep at a speed factor: when the next state may go out (PX4_SIM_SPEED_FACTOR).

Lockstep alone runs as fast as the two processes answer each other (several times real
time for an idle vehicle; docs/DESIGN.md), so a ground station would watch a vehicle live
that much faster. PX4's SITL
runs lockstep at speed factor 1 unless told otherwise; `LockstepPacer` gives the plant the
same: the state at simulated time t goes out no earlier than wall0 + (t - t0) / speed, from
the first state of the connection. Measured from that one origin, the pace does not drift
however the individual exchanges jitter.

A plant that falls more than `max_lag_s` behind that pace (its machine stalled, the autopilot
paused) does not rush through the backlog at full speed, which a ground station would see
as a burst: the origin moves, and the lost wall time is counted as slipped (as the
real-time loop counts it).
"""
from __future__ import annotations

import math
from dataclasses import dataclass


def parse_speed(text: str) -> float:
    """A speed factor from the command line: a number > 0, or `max` (math.inf: unpaced)."""
    if text.strip().lower() == "max":
        return math.inf
    try:
        value = float(text)
    except ValueError:
        raise ValueError(f"speed must be a number > 0 or 'max', got {text!r}") from None
    if not (value > 0 and math.isfinite(value)):
        raise ValueError(f"speed must be a number > 0 or 'max', got {text!r}")
    return value


def format_speed(speed: float) -> str:
    """The command-line spelling of a speed factor (`max` for unpaced)."""
    return "max" if math.isinf(speed) else repr(speed)


@dataclass
class LockstepPacer:
    """Wall times at which lockstep states may go out, `speed` simulated seconds per wall second."""

    speed: float = math.inf
    max_lag_s: float = 0.1
    slips: int = 0
    slipped_s: float = 0.0
    _wall0: float | None = None
    _t0: float = 0.0

    @property
    def paced(self) -> bool:
        return math.isfinite(self.speed)

    def restart(self) -> None:
        """A new connection (or a reset plant): the next state sets the origin."""
        self._wall0 = None

    def due(self, t_sim: float, now: float) -> float:
        """The wall time at which the state at `t_sim` may go out (`now` or later)."""
        if not self.paced:
            return now
        if self._wall0 is None or t_sim < self._t0:
            self._wall0, self._t0 = now, t_sim
            return now
        due = self._wall0 + (t_sim - self._t0) / self.speed
        lag = now - due
        if lag > self.max_lag_s:
            self.slips += 1
            self.slipped_s += lag
            self._wall0 += lag
            return now
        return max(now, due)
