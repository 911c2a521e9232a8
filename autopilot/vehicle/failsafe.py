"""Land detection (simulated time) and the link-loss watchdogs (wall clock).

Land detector, as PX4's multicopter one reasons: on the ground the collective thrust the
controller asks for sinks to its floor (the reference is at or below the vehicle, which
does not move) and the vehicle is still. Landed after LANDED_HOLD_S of simulated time with
|v| < 0.1 m/s and either the collective within 0.1 m g of the controller's thrust floor or
the vehicle within GROUND_CONTACT_M of the ground height it took off from (a landing whose
reference stops at that ground, so the thrust need not sink); when disarmed only stillness
counts (no thrust at all). In the air again once the vehicle is TAKEOFF_HEIGHT_M above the
ground height it landed at.

Watchdogs count wall-clock time: links to the outside world run on the wall clock even in
lockstep, where the simulation may run 20x faster than a ground station sends heartbeats
(MAVLINK_INTEROP, issue "Failsafes").
"""
from __future__ import annotations

import numpy as np

LANDED_HOLD_S = 0.5
STILL_SPEED_M_S = 0.1
TAKEOFF_HEIGHT_M = 0.15
GROUND_CONTACT_M = 0.02  # this close above the known ground counts as standing on it
LOW_THRUST_MARGIN = 0.1  # share of the weight above the thrust floor that still counts as "low"


class LandDetector:
    """Landed / in the air from the state and the commanded collective (simulated time)."""

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self.landed = True  # power-up on the ground
        self.ground_down: float | None = None
        self._low_since: float | None = None

    def update(self, t: float, position: np.ndarray, velocity: np.ndarray, collective_N: float,
               weight_N: float, floor_share: float, armed: bool) -> bool:
        """Absorb one tick; returns True when the landed state changed."""
        down = float(position[2])
        if self.landed:
            if self.ground_down is None or not armed:
                self.ground_down = down
            if armed and self.ground_down - down > TAKEOFF_HEIGHT_M:
                self.landed = False
                self._low_since = None
                return True
            return False
        low = (not armed) or collective_N <= (floor_share + LOW_THRUST_MARGIN) * weight_N
        at_ground = self.ground_down is not None and down >= self.ground_down - GROUND_CONTACT_M
        still = float(np.linalg.norm(velocity)) < STILL_SPEED_M_S
        if not ((low or at_ground) and still):
            self._low_since = None
            return False
        if self._low_since is None:
            self._low_since = t
        if t - self._low_since >= LANDED_HOLD_S - 1e-9:
            self.landed = True
            self.ground_down = down
            return True
        return False


class Watchdog:
    """Time since the last `feed` on the wall clock; `expired` only once it has been fed at all."""

    def __init__(self) -> None:
        self.last: float | None = None

    def feed(self, now: float) -> None:
        self.last = now

    def forget(self) -> None:
        """As never fed (a stream that must start again before it can time out)."""
        self.last = None

    def expired(self, now: float, timeout_s: float) -> bool:
        return self.last is not None and now - self.last > timeout_s

    def alive(self, now: float, timeout_s: float) -> bool:
        return self.last is not None and now - self.last <= timeout_s
