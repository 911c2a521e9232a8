"""Mission items as the wire carries them, and the paper's two missions.

A `MissionItemInt` mirrors MISSION_ITEM_INT field for field: x and y are the int32 wire values
(local frames: metres x 1e4; global frames: degrees x 1e7; other frames: the raw PARAM5/6),
params and z are float32 as on the wire, NaN (or INT32_MAX in x/y) meaning "unset". (The
autopilot's own item, autopilot.vehicle.mission.MissionItem, is the same item in natural units.)
Mission files (QGC WPL 110, QGC .plan) are read and written by gcs_tools.mission_files.

The project's own trajectory items (MAV_CMD_USER range, declared here and in docs/MISSIONS.md):

- OCTO_STEP (31000), the paper's Case 1: the reference jumps at once to (x, y, z) with yaw
  param4 (degrees); the item completes after holding param1 seconds.
- OCTO_CIRCLE (31001), the paper's Case 2: centre (x, y), altitude from z, param1 radius m,
  param2 period s, param3 turns, param4 yaw deg; from the item's start,
  north = cx + r sin(2 pi t / P), east = cy + r cos(2 pi t / P).
"""
from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import astuple, dataclass, fields
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from octo_core.geodesy import DEFAULT_HOME, Home, LocalTangentPlane
from octo_core.mission_wire import xy_scale

OCTO_STEP = mavlink.MAV_CMD_WAYPOINT_USER_1  # 31000
OCTO_CIRCLE = mavlink.MAV_CMD_WAYPOINT_USER_2  # 31001
PROJECT_COMMANDS: dict[int, str] = {OCTO_STEP: "OCTO_STEP", OCTO_CIRCLE: "OCTO_CIRCLE"}

INT32_MAX = 2**31 - 1
INT32_MIN = -(2**31)

PAPER_STEP_YAW_DEG = math.degrees(1.0)  # 57.29578 deg: Case 1 steps yaw by 1 rad
DEFAULT_STEP_HOLD_S = 20.0


def _f32(value: float) -> float:
    """value rounded to float32, as MAVLink carries it (NaN stays NaN)."""
    return float(np.float32(value))


def _same(a: Any, b: Any) -> bool:
    """Equality that treats NaN as equal to NaN."""
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


def command_name(command: int) -> str:
    """Short name of a MAV_CMD ("NAV_LAND", "OCTO_CIRCLE"), or its number when unknown."""
    if command in PROJECT_COMMANDS:
        return PROJECT_COMMANDS[command]
    entry = mavlink.enums["MAV_CMD"].get(command)
    if entry is None or entry.name.endswith("ENUM_END"):
        return str(command)
    return entry.name.removeprefix("MAV_CMD_")


@dataclass(frozen=True, eq=False)
class MissionItemInt:
    """One mission item, field for field a MISSION_ITEM_INT (x, y: int32 wire values)."""

    command: int
    frame: int = mavlink.MAV_FRAME_MISSION
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: int = 0
    y: int = 0
    z: float = 0.0
    seq: int = 0
    current: int = 0
    autocontinue: int = 1
    mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION

    def __post_init__(self) -> None:
        for name, lo, hi in (("command", 0, 65535), ("frame", 0, 255), ("seq", 0, 65535),
                             ("current", 0, 1), ("autocontinue", 0, 1), ("mission_type", 0, 255),
                             ("x", INT32_MIN, INT32_MAX), ("y", INT32_MIN, INT32_MAX)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not lo <= value <= hi:
                raise ValueError(f"mission item {name} must be an integer in {lo}..{hi}, got {value!r}")
            object.__setattr__(self, name, int(value))
        for name in ("param1", "param2", "param3", "param4", "z"):
            value = float(getattr(self, name))
            if math.isinf(value) or (not math.isnan(value) and abs(value) > 3.4e38):
                raise ValueError(f"mission item {name} must be finite or NaN, got {value!r}")
            object.__setattr__(self, name, _f32(value))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, MissionItemInt):
            return NotImplemented
        return all(_same(a, b) for a, b in zip(astuple(self), astuple(other)))

    def __hash__(self) -> int:
        return hash(tuple("nan" if isinstance(v, float) and math.isnan(v) else v for v in astuple(self)))

    @classmethod
    def from_values(cls, command: int, frame: int, params: Sequence[float] = (0.0, 0.0, 0.0, 0.0),
                    x: float = 0.0, y: float = 0.0, z: float = 0.0, **kw: int) -> MissionItemInt:
        """An item from natural units: x, y in degrees (global) or metres (local); NaN = unset."""
        scale = xy_scale(frame)
        p1, p2, p3, p4 = (list(params) + [0.0] * 4)[:4]
        return cls(command, frame, p1, p2, p3, p4, x=to_wire(x, scale), y=to_wire(y, scale), z=z, **kw)

    @classmethod
    def from_message(cls, msg: Any) -> MissionItemInt:
        """From a MISSION_ITEM_INT, or a legacy float MISSION_ITEM (x/y scaled by the frame)."""
        if msg.get_type() == "MISSION_ITEM":
            scale = xy_scale(msg.frame)
            x, y = to_wire(msg.x, scale), to_wire(msg.y, scale)
        else:
            x, y = msg.x, msg.y
        return cls(msg.command, msg.frame, msg.param1, msg.param2, msg.param3, msg.param4, x, y, msg.z,
                   seq=msg.seq, current=min(msg.current, 1), autocontinue=min(msg.autocontinue, 1),
                   mission_type=getattr(msg, "mission_type", 0))

    def to_message(self, target_system: int, target_component: int) -> mavlink.MAVLink_mission_item_int_message:
        """The MISSION_ITEM_INT carrying this item."""
        return mavlink.MAVLink_mission_item_int_message(
            target_system, target_component, self.seq, self.frame, self.command, self.current,
            self.autocontinue, self.param1, self.param2, self.param3, self.param4, self.x, self.y,
            self.z, self.mission_type)

    def replace(self, **changes: Any) -> MissionItemInt:
        """A copy with some fields changed."""
        values = {f.name: getattr(self, f.name) for f in fields(self)}
        values.update(changes)
        return MissionItemInt(**values)

    @property
    def x_value(self) -> float:
        """x in natural units (degrees, metres or raw); NaN when unset (INT32_MAX)."""
        return from_wire(self.x, xy_scale(self.frame))

    @property
    def y_value(self) -> float:
        """y in natural units (degrees, metres or raw); NaN when unset (INT32_MAX)."""
        return from_wire(self.y, xy_scale(self.frame))

    @property
    def name(self) -> str:
        return command_name(self.command)

    def describe(self) -> str:
        """One line for people: seq, command, frame, params and position."""
        def num(v: float) -> str:
            return "nan" if math.isnan(v) else f"{v:g}"
        params = ", ".join(num(p) for p in (self.param1, self.param2, self.param3, self.param4))
        return (f"{self.seq:3d} {self.name:<14} frame {self.frame:<2d} params [{params}] "
                f"x {num(self.x_value)} y {num(self.y_value)} z {num(self.z)}")


def to_wire(value: float, scale: float) -> int:
    """Natural units -> int32 wire value (rounded); NaN -> INT32_MAX (unset)."""
    value = float(value)
    if math.isnan(value):
        return INT32_MAX
    wire = round(value * scale)
    if not INT32_MIN <= wire < INT32_MAX:
        raise ValueError(f"{value} x {scale:g} does not fit a MISSION_ITEM_INT coordinate")
    return int(wire)


def from_wire(wire: int, scale: float) -> float:
    """int32 wire value -> natural units; INT32_MAX -> NaN."""
    return math.nan if wire == INT32_MAX else wire / scale


def numbered(items: Iterable[MissionItemInt]) -> list[MissionItemInt]:
    """Items renumbered 0..n-1 with exactly one current item (the first marked, else the first),
    as a mission upload must carry them."""
    items = list(items)
    first_current = next((i for i, it in enumerate(items) if it.current), 0)
    return [it.replace(seq=i, current=int(i == first_current), mission_type=mavlink.MAV_MISSION_TYPE_MISSION)
            for i, it in enumerate(items)]


# --- The paper's missions -------------------------------------------------------------------

def _check(name: str, value: float, ok: bool, want: str) -> None:
    if not (math.isfinite(value) and ok):
        raise ValueError(f"{name} must be {want}, got {value}")


def _position(north: float, east: float, altitude: float, frame: str, home: Home) -> tuple[int, float, float, float]:
    """(MAV_FRAME, x, y, z) in natural units of the chosen frame for a point about home."""
    if frame == "local":
        return mavlink.MAV_FRAME_LOCAL_NED, north, east, 0.0 - altitude  # 0 - 0 is +0, never "-0" in files
    if frame == "global":
        lat, lon, _ = LocalTangentPlane(home).ned_to_geodetic(np.array([north, east, 0.0]))
        return mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, lat, lon, altitude
    raise ValueError(f"frame must be 'local' or 'global', got {frame!r}")


def step_mission(north: float = 1.0, east: float = 1.0, altitude: float = 1.0,
                 yaw_deg: float = PAPER_STEP_YAW_DEG, hold_s: float = DEFAULT_STEP_HOLD_S,
                 frame: str = "local", home: Home = DEFAULT_HOME) -> list[MissionItemInt]:
    """The paper's Case 1: OCTO_STEP to (north, east, altitude) and yaw, hold, then NAV_LAND there."""
    for name, value in (("north", north), ("east", east), ("yaw_deg", yaw_deg)):
        _check(name, value, True, "finite")
    _check("altitude", altitude, altitude > 0, "a positive number of metres")
    _check("hold_s", hold_s, hold_s >= 0, "a number of seconds >= 0")
    mav_frame, x, y, z = _position(north, east, altitude, frame, home)
    _, _, _, ground = _position(north, east, 0.0, frame, home)
    return numbered([
        MissionItemInt.from_values(OCTO_STEP, mav_frame, (hold_s, 0.0, 0.0, yaw_deg), x, y, z),
        MissionItemInt.from_values(mavlink.MAV_CMD_NAV_LAND, mav_frame, (0.0, 0.0, 0.0, yaw_deg), x, y, ground),
    ])


def circle_mission(radius: float = 0.25, period: float = 10.0, turns: float = 4.0, altitude: float = 5.0,
                   yaw_deg: float = 0.0, centre_north: float = 0.0, centre_east: float = 0.0,
                   frame: str = "local", home: Home = DEFAULT_HOME) -> list[MissionItemInt]:
    """The paper's Case 2: OCTO_CIRCLE about the centre, then NAV_LAND where the circle ends."""
    _check("radius", radius, radius > 0, "a positive number of metres")
    _check("period", period, period > 0, "a positive number of seconds")
    _check("turns", turns, turns > 0, "a positive number")
    _check("altitude", altitude, altitude > 0, "a positive number of metres")
    for name, value in (("yaw_deg", yaw_deg), ("centre_north", centre_north), ("centre_east", centre_east)):
        _check(name, value, True, "finite")
    mav_frame, x, y, z = _position(centre_north, centre_east, altitude, frame, home)
    phase = 2.0 * math.pi * turns
    end_n, end_e = centre_north + radius * math.sin(phase), centre_east + radius * math.cos(phase)
    _, lx, ly, ground = _position(end_n, end_e, 0.0, frame, home)
    return numbered([
        MissionItemInt.from_values(OCTO_CIRCLE, mav_frame, (radius, period, turns, yaw_deg), x, y, z),
        MissionItemInt.from_values(mavlink.MAV_CMD_NAV_LAND, mav_frame, (0.0, 0.0, 0.0, yaw_deg), lx, ly, ground),
    ])
