"""Reference trajectories with analytic first and second derivatives (RotorPy's `update(t)` shape).

Positions are NED about home (altitude is −z); yaw in rad. The two paper cases:
Case 1 step (Sec. IV-A, docs/DESIGN.md §6.1) and Case 2 circle (Sec. IV-B, read as docs/DESIGN.md §6.2 reads it).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from octo_core.cases import PAPER_CASES


@dataclass
class Reference:
    """Desired position/velocity/acceleration (NED) and yaw with its two derivatives."""

    position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    acceleration: np.ndarray = field(default_factory=lambda: np.zeros(3))
    yaw: float = 0.0
    yaw_rate: float = 0.0
    yaw_accel: float = 0.0

    def as_array(self) -> np.ndarray:
        """Packed [pos3, vel3, acc3, yaw, yaw_rate, yaw_accel] for the controller kernel."""
        return np.concatenate((self.position, self.velocity, self.acceleration,
                               [self.yaw, self.yaw_rate, self.yaw_accel])).astype(float)


class Trajectory(Protocol):
    """Anything that answers the reference at time t."""

    def at(self, t: float) -> Reference: ...


def sample_trajectory(traj: Trajectory, ts: np.ndarray) -> np.ndarray:
    """References at every time in `ts` as rows of Reference.as_array() (vectorised when offered)."""
    sample = getattr(traj, "sample", None)
    if sample is not None:
        return sample(np.asarray(ts, dtype=float))
    return np.array([traj.at(float(t)).as_array() for t in ts]).reshape(len(ts), 12)


@dataclass(frozen=True)
class StepReference:
    """Case 1: steps applied at `t0` from rest at the origin (defaults: x = y = 1 m, altitude 1 m, yaw 1 rad)."""

    x: float = 1.0
    y: float = 1.0
    altitude: float = 1.0
    yaw: float = 1.0
    t0: float = 0.0

    def at(self, t: float) -> Reference:
        if t < self.t0:
            return Reference()
        return Reference(position=np.array([self.x, self.y, -self.altitude]), yaw=self.yaw)

    def sample(self, ts: np.ndarray) -> np.ndarray:
        out = np.zeros((ts.shape[0], 12))
        on = ts >= self.t0
        out[on, 0], out[on, 1], out[on, 2], out[on, 9] = self.x, self.y, -self.altitude, self.yaw
        return out


@dataclass(frozen=True)
class CircleReference:
    """Case 2: x = r sin(2πt/P), y = r cos(2πt/P), constant altitude and yaw, from t = 0.

    Defaults r = 0.25 m, P = 10 s, altitude 5 m, yaw 0 (docs/DESIGN.md §6.2).
    """

    radius: float = 0.25
    period: float = 10.0
    altitude: float = 5.0
    yaw: float = 0.0

    def at(self, t: float) -> Reference:
        w = 2.0 * math.pi / self.period
        s, c = math.sin(w * t), math.cos(w * t)
        r = self.radius
        return Reference(
            position=np.array([r * s, r * c, -self.altitude]),
            velocity=np.array([r * w * c, -r * w * s, 0.0]),
            acceleration=np.array([-r * w * w * s, -r * w * w * c, 0.0]),
            yaw=self.yaw,
        )

    def sample(self, ts: np.ndarray) -> np.ndarray:
        w, r = 2.0 * math.pi / self.period, self.radius
        s, c = np.sin(w * ts), np.cos(w * ts)
        out = np.zeros((ts.shape[0], 12))
        out[:, 0], out[:, 1], out[:, 2] = r * s, r * c, -self.altitude
        out[:, 3], out[:, 4] = r * w * c, -r * w * s
        out[:, 6], out[:, 7] = -r * w * w * s, -r * w * w * c
        out[:, 9] = self.yaw
        return out


@dataclass(frozen=True)
class HoldReference:
    """Hold a fixed point and yaw (hover, loiter)."""

    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw: float = 0.0

    def at(self, t: float) -> Reference:
        return Reference(position=np.array(self.position, dtype=float), yaw=self.yaw)



def paper_case(case: str) -> Trajectory:
    """The paper's reference for a case name: Case 1 "step", Case 2 "circle"."""
    if case == "step":
        return StepReference()
    if case == "circle":
        return CircleReference()
    raise ValueError(f"unknown case {case!r}; choose from {PAPER_CASES}")
