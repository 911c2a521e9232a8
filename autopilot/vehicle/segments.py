"""Reference segments with analytic first and second derivatives, for the mission executor.

Every segment answers `at(t)` (t from the segment's start) with the packed reference
`Reference.as_array()` = [pos3 NED, vel3, acc3, yaw, yaw_rate, yaw_accel]. Smooth segments
are C2 (position, velocity and acceleration continuous at both ends), so the ABSMC's
feed-forward ẍ_d never jumps; the paper's trajectories (OCTO_STEP, OCTO_CIRCLE) are the
flight core's references verbatim.
"""
from __future__ import annotations

import math

import numpy as np

from autopilot.control.references import CircleReference

# Rest-to-rest quintic smoothstep s(τ) = 10τ³ − 15τ⁴ + 6τ⁵: peak ṡ = 15/8, peak |s̈| = 10/√3.
_PEAK_SPEED = 15.0 / 8.0
_PEAK_ACCEL = 10.0 / math.sqrt(3.0)


def wrap_pi(a: float) -> float:
    """Angle wrapped to [−π, π)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def packed(position: np.ndarray, velocity: np.ndarray | None = None, acceleration: np.ndarray | None = None,
           yaw: float = 0.0, yaw_rate: float = 0.0, yaw_accel: float = 0.0) -> np.ndarray:
    """A packed reference from its parts (missing derivatives are zero)."""
    out = np.zeros(12)
    out[0:3] = position
    if velocity is not None:
        out[3:6] = velocity
    if acceleration is not None:
        out[6:9] = acceleration
    out[9], out[10], out[11] = yaw, yaw_rate, yaw_accel
    return out


class Hold:
    """A fixed point and yaw, zero derivatives (hover, the paper's step)."""

    duration = math.inf

    def __init__(self, ref: np.ndarray) -> None:
        self.ref = packed(ref[0:3], yaw=float(ref[9]))

    def at(self, t: float) -> np.ndarray:
        return self.ref.copy()


class Quintic:
    """From a reference (p, ṗ, p̈, ψ, ψ̇, ψ̈) to rest at (p1, ψ1) in `duration` s, quintic per axis.

    Axes x, y, z and yaw (yaw unwrapped: the short way round). Boundary conditions match
    position, velocity and acceleration at both ends, so the joint is C2.
    """

    def __init__(self, start: np.ndarray, p1: np.ndarray, yaw1: float, duration: float) -> None:
        self.duration = float(duration)
        p0 = np.array([start[0], start[1], start[2], start[9]])
        v0 = np.array([start[3], start[4], start[5], start[10]])
        a0 = np.array([start[6], start[7], start[8], start[11]])
        target = np.array([p1[0], p1[1], p1[2], start[9] + wrap_pi(yaw1 - start[9])])
        self.end = packed(target[0:3], yaw=float(target[3]))
        T = self.duration
        if T <= 0.0:
            self.c = np.zeros((6, 4))
            self.c[0] = target
            return
        d = target - p0
        self.c = np.array([p0, v0, a0 / 2.0,
                           (20.0 * d - 12.0 * v0 * T - 3.0 * a0 * T * T) / (2.0 * T ** 3),
                           (-30.0 * d + 16.0 * v0 * T + 3.0 * a0 * T * T) / (2.0 * T ** 4),
                           (12.0 * d - 6.0 * v0 * T - a0 * T * T) / (2.0 * T ** 5)])

    def at(self, t: float) -> np.ndarray:
        if t >= self.duration:
            return self.end.copy()
        t = max(t, 0.0)
        c = self.c
        p = c[0] + t * (c[1] + t * (c[2] + t * (c[3] + t * (c[4] + t * c[5]))))
        v = c[1] + t * (2 * c[2] + t * (3 * c[3] + t * (4 * c[4] + t * 5 * c[5])))
        a = 2 * c[2] + t * (6 * c[3] + t * (12 * c[4] + t * 20 * c[5]))
        return np.array([p[0], p[1], p[2], v[0], v[1], v[2], a[0], a[1], a[2], p[3], v[3], a[3]])


def quintic_duration(start: np.ndarray, p1: np.ndarray, yaw1: float, speed: float, accel: float,
                     yaw_rate: float) -> float:
    """Shortest duration keeping the rest-to-rest peaks within speed, acceleration and yaw rate,
    and long enough to bring the starting velocity and acceleration to rest."""
    d = float(np.linalg.norm(np.asarray(p1[0:3]) - start[0:3]))
    dyaw = abs(wrap_pi(yaw1 - float(start[9])))
    v0 = float(np.linalg.norm(start[3:6]))
    a0 = float(np.linalg.norm(start[6:9]))
    candidates = [_PEAK_SPEED * d / speed, math.sqrt(_PEAK_ACCEL * d / accel),
                  _PEAK_SPEED * dyaw / yaw_rate, 3.0 * v0 / accel, 3.0 * math.sqrt(a0 / accel)]
    if abs(float(start[10])) > 0.0:
        candidates.append(3.0 * abs(float(start[10])) / yaw_rate)
    return max(candidates)


class Descent:
    """Straight down from rest at `start` at `speed` m/s, reached through a smoothstep ramp of `ramp` s.

    v_z(t) = v S(t/T_r) with S the quintic smoothstep, so z(t) = z0 + v T_r I(t/T_r) with
    I(τ) = 2.5τ⁴ − 3τ⁵ + τ⁶ during the ramp (I(1) = 1/2), then constant speed. With no
    `ground_down` it has no end: the land detector ends it. With the ground's down known it
    brakes through the mirrored ramp to rest exactly at the ground and stays there, so the
    reference never goes below the ground (a distance shorter than one ramp up and down
    lowers the speed so both fit).
    """

    def __init__(self, start: np.ndarray, speed: float, ramp: float, ground_down: float | None = None) -> None:
        self.p0 = np.array(start[0:3], dtype=float)
        self.yaw = float(start[9])
        self.speed = float(speed)
        self.ramp = float(ramp)
        self.drop = self.duration = math.inf
        if ground_down is not None:
            self.drop = max(float(ground_down) - self.p0[2], 0.0)
            self.speed = min(self.speed, self.drop / self.ramp)  # the two ramps together cover v T_r
            cruise = (self.drop - self.speed * self.ramp) / self.speed if self.speed > 0.0 else 0.0
            self.duration = 2.0 * self.ramp + cruise

    def _down(self, t: float) -> tuple[float, float, float]:
        """Distance descended, its rate and acceleration at t (no ground)."""
        v, T = self.speed, self.ramp
        t = max(t, 0.0)
        if t < T:
            u = t / T
            return (v * T * (2.5 * u ** 4 - 3.0 * u ** 5 + u ** 6), v * (10.0 * u ** 3 - 15.0 * u ** 4 + 6.0 * u ** 5),
                    v / T * (30.0 * u ** 2 - 60.0 * u ** 3 + 30.0 * u ** 4))
        return v * (T / 2.0 + (t - T)), v, 0.0

    def at(self, t: float) -> np.ndarray:
        if t >= self.duration:
            z, vz, az = self.drop, 0.0, 0.0
        elif t > self.duration - self.ramp:  # braking mirrors the ramp up
            z, vz, az = self._down(self.duration - t)
            z, az = self.drop - z, -az
        else:
            z, vz, az = self._down(t)
        return packed(self.p0 + np.array([0.0, 0.0, z]), np.array([0.0, 0.0, vz]),
                      np.array([0.0, 0.0, az]), yaw=self.yaw)


class CircleAbout:
    """OCTO_CIRCLE: autopilot.control.references.CircleReference offset by the centre (paper Case 2).

    north = cx + r sin(2πt/P), east = cy + r cos(2πt/P), down fixed, from the item's start.
    """

    def __init__(self, centre_north: float, centre_east: float, down: float, radius: float,
                 period: float, turns: float, yaw: float) -> None:
        self.circle = CircleReference(radius=radius, period=period, altitude=-down, yaw=yaw)
        self.centre = np.array([centre_north, centre_east])
        self.duration = turns * period

    def at(self, t: float) -> np.ndarray:
        out = self.circle.at(t).as_array()
        out[0:2] += self.centre
        return out


class LoiterCircle:
    """NAV_LOITER_TURNS: `turns` around a centre at constant height, C2 throughout.

    Position c + r [cos θ, sin θ] (θ from north towards east: positive radius flies
    clockwise seen from above, as the spec says). The angular rate rises from 0 to ω = v/r
    with a smoothstep over T_r and falls back the same way at the end, so the reference
    enters and leaves at rest.
    """

    def __init__(self, centre: np.ndarray, radius: float, turns: float, speed: float, accel: float,
                 theta0: float, yaw: float) -> None:
        self.centre = np.array(centre[0:3], dtype=float)
        self.r = abs(radius)
        self.sign = 1.0 if radius >= 0 else -1.0
        self.theta0 = theta0
        self.yaw = yaw
        total = 2.0 * math.pi * turns
        w = min(speed / self.r, math.sqrt(accel / self.r))
        ramp = max(2.0 * w * self.r / accel, 0.5)
        if w * ramp > total:  # too short for full speed: lower the rate so both ramps fit
            w = total / ramp
        self.w, self.ramp, self.total = w, ramp, total
        self.cruise = (total - w * ramp) / w
        self.duration = 2.0 * ramp + self.cruise

    def _angle(self, t: float) -> tuple[float, float, float]:
        w, T = self.w, self.ramp
        t = min(max(t, 0.0), self.duration)
        if t < T:
            u = t / T
            return (w * T * (2.5 * u ** 4 - 3.0 * u ** 5 + u ** 6),
                    w * (10 * u ** 3 - 15 * u ** 4 + 6 * u ** 5), w / T * (30 * u ** 2 - 60 * u ** 3 + 30 * u ** 4))
        if t < T + self.cruise:
            return w * T / 2.0 + w * (t - T), w, 0.0
        th, dth, ddth = self._angle(self.duration - t)  # the ramp down mirrors the ramp up
        return self.total - th, dth, -ddth

    def at(self, t: float) -> np.ndarray:
        th, dth, ddth = self._angle(t)
        s = self.sign
        ang = self.theta0 + s * th
        c, sn = math.cos(ang), math.sin(ang)
        r = self.r
        pos = self.centre + np.array([r * c, r * sn, 0.0])
        vel = np.array([-r * sn, r * c, 0.0]) * s * dth
        acc = (np.array([-r * sn, r * c, 0.0]) * s * ddth - np.array([r * c, r * sn, 0.0]) * dth * dth)
        return packed(pos, vel, acc, yaw=self.yaw)
