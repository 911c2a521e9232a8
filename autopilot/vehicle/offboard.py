"""Offboard setpoints (SET_POSITION_TARGET_LOCAL_NED, 84) → the controller's reference.

type_mask bits (POSITION_TARGET_TYPEMASK) say which fields to ignore: x/y/z 1/2/4, vx/vy/vz
8/16/32, afx/afy/afz 64/128/256, force 512, yaw 1024, yaw_rate 2048. Per axis: a given
position is used as is; an ignored position integrates the given velocity from the
previous reference (or holds); ignored velocity and acceleration are zero. An ignored yaw
integrates the given yaw rate (or holds). Only MAV_FRAME_LOCAL_NED is accepted; force
setpoints (bit 512) are refused, this controller flies positions.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

IGNORE_POS = (1, 2, 4)
IGNORE_VEL = (8, 16, 32)
IGNORE_ACC = (64, 128, 256)
FORCE = 512
IGNORE_YAW = 1024
IGNORE_YAW_RATE = 2048


@dataclass
class Setpoint:
    """One decoded setpoint; None where the type_mask ignores the field."""

    position: list[float | None]
    velocity: list[float | None]
    acceleration: list[float | None]
    yaw: float | None
    yaw_rate: float | None


def decode(msg: mavlink.MAVLink_set_position_target_local_ned_message) -> Setpoint | str:
    """The setpoint a message carries, or the reason it is refused."""
    if msg.coordinate_frame != mavlink.MAV_FRAME_LOCAL_NED:
        return f"offboard frame {msg.coordinate_frame} unsupported (use LOCAL_NED)"
    m = msg.type_mask
    if m & FORCE:
        return "offboard force setpoints unsupported"

    def pick(bits: tuple[int, ...], values: tuple[float, ...]) -> list[float | None]:
        return [None if m & b else float(v) for b, v in zip(bits, values)]

    sp = Setpoint(pick(IGNORE_POS, (msg.x, msg.y, msg.z)), pick(IGNORE_VEL, (msg.vx, msg.vy, msg.vz)),
                  pick(IGNORE_ACC, (msg.afx, msg.afy, msg.afz)),
                  None if m & IGNORE_YAW else float(msg.yaw), None if m & IGNORE_YAW_RATE else float(msg.yaw_rate))
    values = [v for v in (*sp.position, *sp.velocity, *sp.acceleration, sp.yaw, sp.yaw_rate) if v is not None]
    if not np.all(np.isfinite(values)):
        return "offboard setpoint not finite"
    return sp


def offboard_reference(sp: Setpoint, prev: np.ndarray, dt: float) -> np.ndarray:
    """The reference for this tick from the latest setpoint and the previous reference."""
    out = np.zeros(12)
    for i in range(3):
        v = sp.velocity[i]
        p = sp.position[i]
        out[3 + i] = 0.0 if v is None else v
        out[6 + i] = 0.0 if sp.acceleration[i] is None else sp.acceleration[i]
        out[i] = p if p is not None else prev[i] + out[3 + i] * dt
    out[10] = 0.0 if sp.yaw_rate is None else sp.yaw_rate
    out[9] = sp.yaw if sp.yaw is not None else prev[9] + out[10] * dt
    return out
