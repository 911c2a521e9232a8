"""Mission items in natural units, their validation and the stored mission (vehicle logic).

Items are kept in natural units (degrees for global frames, metres for local ones, NaN
where unset); the wire's int32 form and the transfer protocol are `autopilot.gcs.mission_protocol`.
Every item is validated when it arrives (`validate_item`, a MAV_MISSION_RESULT); the
`MissionStore` is replaced whole, only by a complete and accepted upload.
"""
from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

from pymavlink.dialects.v20 import common as mavlink

from octo_core.mission_wire import MAV_CMD_OCTO_CIRCLE, MAV_CMD_OCTO_STEP

MAX_ITEMS = 500

# Bounds of what a mission may ask for (the controller's plausibility bound is 10 km, 100 m/s).
MAX_RANGE_M = 5000.0
MAX_ALTITUDE_M = 5000.0
MAX_SPEED_M_S = 20.0
MAX_ACCEL_M_S2 = 20.0
MAX_RADIUS_M = 1000.0
MAX_TURNS = 1.0e4

GLOBAL_AMSL_FRAMES = (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT)
GLOBAL_RELATIVE_FRAMES = (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
GLOBAL_FRAMES = GLOBAL_AMSL_FRAMES + GLOBAL_RELATIVE_FRAMES
LOCAL_FRAMES = (mavlink.MAV_FRAME_LOCAL_NED,)
POSITION_FRAMES = GLOBAL_FRAMES + LOCAL_FRAMES
ANY_FRAMES = POSITION_FRAMES + (mavlink.MAV_FRAME_MISSION,)


@dataclass(frozen=True)
class MissionItem:
    """One mission item in natural units: x/y degrees (global frames) or metres (local), z as sent."""

    seq: int
    frame: int
    command: int
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    current: int = 0
    autocontinue: int = 1

    @property
    def params(self) -> tuple[float, ...]:
        return (self.param1, self.param2, self.param3, self.param4, self.x, self.y, self.z)


# --- validation ------------------------------------------------------------------------

def _finite(v: float) -> bool:
    return math.isfinite(v)


def _optional_nonneg(v: float) -> bool:
    return math.isnan(v) or (_finite(v) and v >= 0.0)


def yaw_ok(v: float) -> bool:
    """A yaw in degrees as items and commands carry it: NaN (keep the heading) or within ±360."""
    return math.isnan(v) or (_finite(v) and abs(v) <= 360.0)


def _position_result(item: MissionItem, optional: bool) -> int:
    """Check x/y/z of a positional item; `optional`: NaN (or 0, 0 in a global frame) means "here"."""
    x, y, z = item.x, item.y, item.z
    unset_xy = math.isnan(x) and math.isnan(y) or (item.frame in GLOBAL_FRAMES and x == 0.0 and y == 0.0)
    if not unset_xy:
        if item.frame in GLOBAL_FRAMES:
            if not (_finite(x) and -90.0 <= x <= 90.0):
                return mavlink.MAV_MISSION_INVALID_PARAM5_X
            if not (_finite(y) and -180.0 <= y <= 180.0):
                return mavlink.MAV_MISSION_INVALID_PARAM6_Y
        else:
            if not (_finite(x) and abs(x) <= MAX_RANGE_M):
                return mavlink.MAV_MISSION_INVALID_PARAM5_X
            if not (_finite(y) and abs(y) <= MAX_RANGE_M):
                return mavlink.MAV_MISSION_INVALID_PARAM6_Y
    elif not optional:
        return mavlink.MAV_MISSION_INVALID_PARAM5_X
    if math.isnan(z):
        return mavlink.MAV_MISSION_ACCEPTED if optional else mavlink.MAV_MISSION_INVALID_PARAM7
    if not _finite(z):
        return mavlink.MAV_MISSION_INVALID_PARAM7
    return mavlink.MAV_MISSION_ACCEPTED


def validate_item(item: MissionItem) -> int:
    """MAV_MISSION_RESULT for one item: ACCEPTED, UNSUPPORTED(_FRAME) or INVALID_PARAMn.

    Ranges beyond the item's own (distance from home, altitude) need home and are checked
    by `feasibility.check_mission` before the mission replaces the stored one.
    """
    c, f = item.command, item.frame
    if c not in SUPPORTED_COMMANDS:
        return mavlink.MAV_MISSION_UNSUPPORTED
    frames = ANY_FRAMES if c in (mavlink.MAV_CMD_DO_CHANGE_SPEED, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH,
                                 mavlink.MAV_CMD_NAV_LAND) else POSITION_FRAMES
    if f not in frames:
        return mavlink.MAV_MISSION_UNSUPPORTED_FRAME
    p1, p2, p3, p4 = item.param1, item.param2, item.param3, item.param4
    if c == mavlink.MAV_CMD_NAV_WAYPOINT:
        if not _optional_nonneg(p1):
            return mavlink.MAV_MISSION_INVALID_PARAM1
        if not (_optional_nonneg(p2) and (math.isnan(p2) or p2 <= MAX_RANGE_M)):
            return mavlink.MAV_MISSION_INVALID_PARAM2
        if not (math.isnan(p3) or _finite(p3)):
            return mavlink.MAV_MISSION_INVALID_PARAM3
        if not yaw_ok(p4):
            return mavlink.MAV_MISSION_INVALID_PARAM4
        return _position_result(item, optional=False)
    if c == mavlink.MAV_CMD_NAV_LOITER_TURNS:
        if not (_finite(p1) and 0.0 < p1 <= MAX_TURNS):
            return mavlink.MAV_MISSION_INVALID_PARAM1
        if not (math.isnan(p3) or (_finite(p3) and abs(p3) <= MAX_RADIUS_M)):
            return mavlink.MAV_MISSION_INVALID_PARAM3
        return _position_result(item, optional=True)
    if c == mavlink.MAV_CMD_NAV_LOITER_TIME:
        if not (_finite(p1) and p1 >= 0.0):
            return mavlink.MAV_MISSION_INVALID_PARAM1
        return _position_result(item, optional=True)
    if c == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
        return mavlink.MAV_MISSION_ACCEPTED
    if c == mavlink.MAV_CMD_NAV_LAND:
        if not yaw_ok(p4):
            return mavlink.MAV_MISSION_INVALID_PARAM4
        if f == mavlink.MAV_FRAME_MISSION:
            return mavlink.MAV_MISSION_ACCEPTED
        return _position_result(replace(item, z=math.nan), optional=True)
    if c == mavlink.MAV_CMD_NAV_TAKEOFF:
        if not yaw_ok(p4):
            return mavlink.MAV_MISSION_INVALID_PARAM4
        return _position_result(item, optional=True) if _finite(item.z) else mavlink.MAV_MISSION_INVALID_PARAM7
    if c == mavlink.MAV_CMD_DO_CHANGE_SPEED:
        if not (math.isnan(p1) or p1 in (0.0, 1.0, 2.0, 3.0)):
            return mavlink.MAV_MISSION_INVALID_PARAM1
        if not (p2 in (-1.0, -2.0) or (_finite(p2) and 0.0 < p2 <= MAX_SPEED_M_S)):
            return mavlink.MAV_MISSION_INVALID_PARAM2
        return mavlink.MAV_MISSION_ACCEPTED
    if c == MAV_CMD_OCTO_STEP:
        if not (_finite(p1) and p1 >= 0.0):
            return mavlink.MAV_MISSION_INVALID_PARAM1
        if not yaw_ok(p4):
            return mavlink.MAV_MISSION_INVALID_PARAM4
        return _position_result(item, optional=False)
    if c == MAV_CMD_OCTO_CIRCLE:
        if not (_finite(p1) and 0.0 < p1 <= MAX_RADIUS_M):
            return mavlink.MAV_MISSION_INVALID_PARAM1
        if not (_finite(p2) and p2 > 0.0):
            return mavlink.MAV_MISSION_INVALID_PARAM2
        w = 2.0 * math.pi / p2
        if p1 * w > MAX_SPEED_M_S or p1 * w * w > MAX_ACCEL_M_S2:
            return mavlink.MAV_MISSION_INVALID_PARAM2
        if not (_finite(p3) and 0.0 < p3 <= MAX_TURNS):
            return mavlink.MAV_MISSION_INVALID_PARAM3
        if not yaw_ok(p4):
            return mavlink.MAV_MISSION_INVALID_PARAM4
        return _position_result(item, optional=False)
    return mavlink.MAV_MISSION_UNSUPPORTED  # pragma: no cover - SUPPORTED_COMMANDS is exhaustive


SUPPORTED_COMMANDS = frozenset((
    mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_CMD_NAV_LOITER_TURNS, mavlink.MAV_CMD_NAV_LOITER_TIME,
    mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_CMD_NAV_TAKEOFF,
    mavlink.MAV_CMD_DO_CHANGE_SPEED, MAV_CMD_OCTO_STEP, MAV_CMD_OCTO_CIRCLE))


# --- the stored mission ----------------------------------------------------------------

class MissionStore:
    """The vehicle's mission (a tuple of items, replaced whole) and its current item."""

    def __init__(self) -> None:
        self.items: tuple[MissionItem, ...] = ()
        self.current = 0
        self.listeners: list[Callable[[], None]] = []  # told after every replacement

    def replace(self, items: Sequence[MissionItem]) -> None:
        self.items = tuple(items)
        self.current = 0
        for listener in self.listeners:
            listener()


@dataclass(frozen=True)
class Verdict:
    """A MAV_MISSION_RESULT for a whole mission and the STATUSTEXTs that explain a refusal."""

    result: int
    texts: tuple[str, ...] = ()

    @property
    def ok(self) -> bool:
        return self.result == mavlink.MAV_MISSION_ACCEPTED


