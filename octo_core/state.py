"""Vehicle state as the autopilot sees it: NED world, FRD body, ZYX Euler, SI units.

This is the one record that crosses every boundary (plant → link → controller), so
the plant, the MAVLink decoders and the controller all speak it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from octo_core.frames import euler_of


def euler_from_quaternion(q: np.ndarray) -> np.ndarray:
    """ZYX Euler angles [roll, pitch, yaw] from a body→NED quaternion [w, x, y, z]."""
    return np.array(euler_of(*(float(v) for v in q)))


def euler_from_quaternions(q: np.ndarray) -> np.ndarray:
    """Row-wise ZYX Euler angles (n×3) from body→NED quaternions (n×4, [w, x, y, z])."""
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    roll = np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2.0 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return np.column_stack((roll, pitch, yaw))


def quaternion_from_euler(euler: np.ndarray) -> np.ndarray:
    """Body→NED quaternion [w, x, y, z] from ZYX Euler angles [roll, pitch, yaw]."""
    roll, pitch, yaw = (float(v) for v in euler)
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return np.array([
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ])


@dataclass
class VehicleState:
    """Rigid-body state of the vehicle about home.

    position_ned   m, NED about home (z down: altitude is -z)
    velocity_ned   m/s, NED
    quaternion     body(FRD)→NED, [w, x, y, z]
    body_rates     rad/s, FRD [p, q, r]
    accel_body     m/s², specific force measured by an accelerometer, FRD
    rotor_speeds   rad/s, one per rotor (empty when the source does not report them)
    landed         True while the vehicle rests on the ground (when known)
    """

    t: float = 0.0
    position_ned: np.ndarray = field(default_factory=lambda: np.zeros(3))
    velocity_ned: np.ndarray = field(default_factory=lambda: np.zeros(3))
    quaternion: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))
    body_rates: np.ndarray = field(default_factory=lambda: np.zeros(3))
    accel_body: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, -9.81]))
    rotor_speeds: np.ndarray = field(default_factory=lambda: np.zeros(0))
    landed: bool = False

    @property
    def euler(self) -> np.ndarray:
        """ZYX Euler angles [roll, pitch, yaw] in rad."""
        return euler_from_quaternion(self.quaternion)

    @property
    def tilt_deg(self) -> float:
        """The angle between the body z axis and the vertical, deg: acos of R e3's down component."""
        w, x, y, z = (float(v) for v in self.quaternion)
        n2 = w * w + x * x + y * y + z * z
        return math.degrees(math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (x * x + y * y) / n2))))

    def is_finite(self) -> bool:
        """True when every numeric field is finite."""
        return all(
            bool(np.all(np.isfinite(a)))
            for a in (self.position_ned, self.velocity_ned, self.quaternion,
                      self.body_rates, self.accel_body, self.rotor_speeds)
        ) and math.isfinite(self.t)
