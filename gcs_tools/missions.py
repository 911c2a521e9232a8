"""Mission items, the paper's two missions, and mission files (QGC WPL 110, QGC .plan).

A `MissionItemInt` mirrors MISSION_ITEM_INT field for field: x and y are the int32 wire values
(local frames: metres x 1e4; global frames: degrees x 1e7; other frames: the raw PARAM5/6),
params and z are float32 as on the wire, NaN (or INT32_MAX in x/y) meaning "unset". (The
autopilot's own item, autopilot.vehicle.mission.MissionItem, is the same item in natural units.)

The project's own trajectory items (MAV_CMD_USER range, declared here and in docs/MISSIONS.md):

- OCTO_STEP (31000), the paper's Case 1: the reference jumps at once to (x, y, z) with yaw
  param4 (degrees); the item completes after holding param1 seconds.
- OCTO_CIRCLE (31001), the paper's Case 2: centre (x, y), altitude from z, param1 radius m,
  param2 period s, param3 turns, param4 yaw deg; from the item's start,
  north = cx + r sin(2 pi t / P), east = cy + r cos(2 pi t / P).

WPL files are text dumps of the float MISSION_ITEM; tools disagree on how x/y map to the
integer wire values, hence the `flavour` of a file (docs/MISSIONS.md has the table):

- ``spec`` (default): MAVLink's units, local frames in metres, global frames in degrees.
- ``qgc``: wire = value x 1e7 for every frame and command, as QGroundControl's PlanManager
  uploads (and Mission Planner for the global frames it uses); a local x of 1 m is 0.0001.
- ``mavproxy``: MAVProxy 1.8: wire = int(value x 1e7) for commands that have a location in
  the MAV_CMD metadata, wire = int(value) for the others (OCTO_STEP, OCTO_CIRCLE).

For global frames and standard navigation commands the three agree.
"""
from __future__ import annotations

import json
import math
from collections.abc import Iterable, Sequence
from dataclasses import astuple, dataclass, fields
from decimal import ROUND_DOWN, ROUND_HALF_EVEN, Decimal, DecimalException, InvalidOperation
from pathlib import Path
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
MAV_FRAME_GLOBAL = mavlink.MAV_FRAME_GLOBAL  # 0, AMSL
MAV_FRAME_LOCAL_NED = mavlink.MAV_FRAME_LOCAL_NED  # 1
MAV_FRAME_MISSION = mavlink.MAV_FRAME_MISSION  # 2
MAV_FRAME_GLOBAL_RELATIVE_ALT = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT  # 3
MAV_CMD_NAV_WAYPOINT = mavlink.MAV_CMD_NAV_WAYPOINT  # 16
MAV_CMD_NAV_LAND = mavlink.MAV_CMD_NAV_LAND  # 21
FLAVOURS = ("spec", "qgc", "mavproxy")
HOME_ITEM_CHOICES = ("auto", "yes", "no")

PAPER_STEP_YAW_DEG = math.degrees(1.0)  # 57.29578 deg: Case 1 steps yaw by 1 rad
DEFAULT_STEP_HOLD_S = 20.0


class MissionFileError(ValueError):
    """A malformed mission file; the message names the file and the line (WPL) or item/key (.plan)."""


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


def has_location(command: int) -> bool:
    """Whether the MAV_CMD metadata says x/y are a position (MAVProxy's rule for scaling them)."""
    entry = mavlink.enums["MAV_CMD"].get(command)
    return bool(getattr(entry, "has_location", False)) if entry is not None else False


@dataclass(frozen=True, eq=False)
class MissionItemInt:
    """One mission item, field for field a MISSION_ITEM_INT (x, y: int32 wire values)."""

    command: int
    frame: int = MAV_FRAME_MISSION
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
        return MAV_FRAME_LOCAL_NED, north, east, 0.0 - altitude  # 0 - 0 is +0, never "-0" in files
    if frame == "global":
        lat, lon, _ = LocalTangentPlane(home).ned_to_geodetic(np.array([north, east, 0.0]))
        return MAV_FRAME_GLOBAL_RELATIVE_ALT, lat, lon, altitude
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
        MissionItemInt.from_values(MAV_CMD_NAV_LAND, mav_frame, (0.0, 0.0, 0.0, yaw_deg), x, y, ground),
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
        MissionItemInt.from_values(MAV_CMD_NAV_LAND, mav_frame, (0.0, 0.0, 0.0, yaw_deg), lx, ly, ground),
    ])


# --- Files ----------------------------------------------------------------------------------

@dataclass
class MissionFile:
    """A mission read from a file: its items (seq 0..n-1), the home it names (if any), its origin."""

    items: list[MissionItemInt]
    home: Home | None
    source: str
    format: str


def _float_text(value: float) -> str:
    """Shortest text that reads back as the same float32 ("nan" for NaN)."""
    if math.isnan(value):
        return "nan"
    return np.format_float_positional(np.float32(value), trim="-")


def _scaled_int_text(units: int, decimals: int) -> str:
    """The exact decimal text of units x 10^-decimals."""
    if decimals == 0:
        return str(units)
    sign = "-" if units < 0 else ""
    digits = str(abs(units)).rjust(decimals + 1, "0")
    return f"{sign}{digits[:-decimals]}.{digits[-decimals:]}"


def _xy_text(wire: int, command: int, frame: int, flavour: str) -> str:
    """x or y of an item as a WPL field in the file's flavour (exact, no float rounding)."""
    if wire == INT32_MAX:
        return "nan"
    if flavour == "mavproxy":
        if not has_location(command):
            return str(wire)
        # MAVProxy truncates int(value * 1e7): half a unit away from zero makes that exact.
        return _scaled_int_text(wire * 10 + (5 if wire >= 0 else -5), 8)
    scale = 1e7 if flavour == "qgc" else xy_scale(frame)
    return _scaled_int_text(wire, {1e7: 7, 1e4: 4, 1.0: 0}[scale])


def _xy_wire(text: str, command: int, frame: int, flavour: str) -> int:
    """A WPL x or y field -> int32 wire value, by the file's flavour."""
    try:
        value = Decimal(text.strip())
    except InvalidOperation:
        raise ValueError(f"not a number: {text!r}") from None
    if value.is_nan():
        return INT32_MAX
    if not value.is_finite():
        raise ValueError(f"not a finite number: {text!r}")
    try:
        if flavour == "mavproxy":
            scaled = value * Decimal(10**7) if has_location(command) else value
            wire = int(scaled.to_integral_value(rounding=ROUND_DOWN))
        else:
            scale = 10**7 if flavour == "qgc" else int(xy_scale(frame))
            wire = int((value * Decimal(scale)).to_integral_value(rounding=ROUND_HALF_EVEN))
    except DecimalException:  # beyond what a Decimal holds (1e999999999): far beyond int32 too
        raise ValueError(f"{text.strip()} is out of range for a MISSION_ITEM_INT coordinate") from None
    if not INT32_MIN <= wire < INT32_MAX:
        raise ValueError(f"{text} is out of range for a MISSION_ITEM_INT coordinate")
    return wire


def _check_flavour(flavour: str) -> None:
    if flavour not in FLAVOURS:
        raise ValueError(f"flavour must be one of {FLAVOURS}, got {flavour!r}")


def write_wpl(path: str | Path, items: Sequence[MissionItemInt], home: Home | None = DEFAULT_HOME,
              flavour: str = "spec") -> Path:
    """Write a QGC WPL 110 file: home at seq 0 (frame 0, AMSL, as ArduPilot tools and QGC expect),
    then the items from seq 1. The mavproxy flavour writes no home line: MAVProxy uploads every
    line, and this autopilot keeps no home item."""
    _check_flavour(flavour)
    lines = ["QGC WPL 110"]
    offset = 0
    if home is not None and flavour != "mavproxy":
        lines.append("\t".join(["0", "1", "0", str(MAV_CMD_NAV_WAYPOINT), "0", "0", "0", "0",
                                f"{home.lat_deg:.7f}", f"{home.lon_deg:.7f}", _float_text(home.alt_m), "1"]))
        offset = 1
    for i, it in enumerate(numbered(items)):
        lines.append("\t".join([
            str(i + offset), str(it.current), str(it.frame), str(it.command),
            *(_float_text(p) for p in (it.param1, it.param2, it.param3, it.param4)),
            _xy_text(it.x, it.command, it.frame, flavour), _xy_text(it.y, it.command, it.frame, flavour),
            _float_text(it.z), str(it.autocontinue)]))
    path = Path(path)
    path.write_text("\n".join(lines) + "\n", encoding="ascii")
    return path


def _wpl_int(text: str, name: str, lo: int, hi: int) -> int:
    try:
        value = int(text)
    except ValueError:
        try:
            as_float = float(text)
        except ValueError:
            raise ValueError(f"{name} is not an integer: {text!r}") from None
        if not as_float.is_integer():
            raise ValueError(f"{name} is not an integer: {text!r}") from None
        value = int(as_float)  # Mission Planner may write "16.000000"
    if not lo <= value <= hi:
        raise ValueError(f"{name} must be in {lo}..{hi}, got {value}")
    return value


def _wpl_float(text: str, name: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise ValueError(f"{name} is not a number: {text!r}") from None
    if math.isinf(value):
        raise ValueError(f"{name} must be finite or nan, got {text!r}")
    return value


WPL_FIELDS = ("seq", "current", "frame", "command", "param1", "param2", "param3", "param4",
              "x", "y", "z", "autocontinue")


def _is_home_line(fields_: list[str]) -> bool:
    """ArduPilot's home item: seq 0, frame 0 (global, AMSL), NAV_WAYPOINT."""
    try:
        return int(fields_[0]) == 0 and int(fields_[2]) == MAV_FRAME_GLOBAL and int(float(fields_[3])) == 16
    except ValueError:
        return False


def read_wpl(path: str | Path, flavour: str = "spec", home_item: str = "auto") -> MissionFile:
    """Read a QGC WPL 110 (or old 120) file as QGC, MAVProxy or Mission Planner write it.

    home_item: "auto" treats a first line with seq 0, frame 0 and NAV_WAYPOINT as home (the
    ArduPilot convention) and returns it as MissionFile.home, not as an item; "yes" always takes
    the first line as home, "no" never. Blank lines and "#" comments are skipped; fields may be
    separated by tabs or spaces; seq must count up by one from the first item.
    Raises MissionFileError naming the file and line.
    """
    _check_flavour(flavour)
    if home_item not in HOME_ITEM_CHOICES:
        raise ValueError(f"home_item must be one of {HOME_ITEM_CHOICES}, got {home_item!r}")
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as exc:
        raise MissionFileError(f"{path}: not a text file ({exc.reason} at byte {exc.start})") from None
    lines = text.splitlines()
    header = lines[0].strip() if lines else ""
    if header not in ("QGC WPL 110", "QGC WPL 120"):
        raise MissionFileError(f"{path}:1: expected the header 'QGC WPL 110', found {header[:40]!r}")
    home: Home | None = None
    items: list[MissionItemInt] = []
    first = True
    expected_seq: int | None = None
    for lineno, raw in enumerate(lines[1:], start=2):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.split()
        where = f"{path}:{lineno}"
        if len(parts) != len(WPL_FIELDS):
            raise MissionFileError(f"{where}: expected {len(WPL_FIELDS)} fields "
                                   f"({' '.join(WPL_FIELDS)}), found {len(parts)}")
        is_home = first and header == "QGC WPL 110" and (
            home_item == "yes" or (home_item == "auto" and _is_home_line(parts)))
        first = False
        try:
            if is_home:
                lat, lon, alt = (_wpl_float(parts[i], n)
                                 for i, n in ((8, "latitude"), (9, "longitude"), (10, "altitude")))
                home = Home(lat, lon, alt)
                expected_seq = _wpl_int(parts[0], "seq", 0, 65535) + 1
                continue
            seq = _wpl_int(parts[0], "seq", 0, 65535)
            if expected_seq is not None and seq != expected_seq:
                raise ValueError(f"seq {seq} where {expected_seq} was expected (items must count up by one)")
            expected_seq = seq + 1
            current = _wpl_int(parts[1], "current", 0, 1)
            frame = _wpl_int(parts[2], "frame", 0, 255)
            if frame not in mavlink.enums["MAV_FRAME"] or frame >= mavlink.MAV_FRAME_ENUM_END:
                raise ValueError(f"frame {frame} is not a MAV_FRAME")
            command = _wpl_int(parts[3], "command", 0, 65535)
            p1, p2, p3, p4 = (_wpl_float(parts[4 + i], f"param{i + 1}") for i in range(4))
            x = _xy_wire(parts[8], command, frame, flavour)
            y = _xy_wire(parts[9], command, frame, flavour)
            z = _wpl_float(parts[10], "z")
            autocontinue = _wpl_int(parts[11], "autocontinue", 0, 1)
            items.append(MissionItemInt(command, frame, p1, p2, p3, p4, x=x, y=y, z=z, current=current,
                                     autocontinue=autocontinue))
        except ValueError as exc:
            raise MissionFileError(f"{where}: {exc}") from None
    return MissionFile(_renumbered(items), home, str(path), "wpl")


def _renumbered(items: list[MissionItemInt]) -> list[MissionItemInt]:
    """Items renumbered from 0, `current` flags as read (a file's items need not mark one)."""
    return [it.replace(seq=i) for i, it in enumerate(items)]


def _plan_number(value: Any, where: str, allow_null: bool = False) -> float:
    if value is None and allow_null:
        return math.nan
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise MissionFileError(f"{where}: expected a number{' or null' if allow_null else ''}, got {value!r}")
    try:
        number = float(value)
    except OverflowError:  # an integer with hundreds of digits
        raise MissionFileError(f"{where}: {str(value)[:20]}... is out of range") from None
    if not math.isfinite(number):  # JSON's Infinity/NaN (QGroundControl writes null for unset)
        raise MissionFileError(f"{where}: expected a finite number{' or null' if allow_null else ''}, got {value!r}")
    return number


def _plan_int(value: Any, where: str, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or (
            isinstance(value, float) and not value.is_integer()):
        raise MissionFileError(f"{where}: expected an integer, got {str(value)[:40]}")
    if not lo <= int(value) <= hi:
        raise MissionFileError(f"{where}: must be in {lo}..{hi}, got {str(int(value))[:20]}")
    return int(value)


def _plan_item(item: Any, where: str) -> MissionItemInt:
    """One mission.items[] entry of a .plan (SimpleItem only)."""
    if not isinstance(item, dict):
        raise MissionFileError(f"{where}: expected an object, got {type(item).__name__}")
    kind = item.get("type")
    if kind == "ComplexItem":
        sub = item.get("complexItemType", "?")
        raise MissionFileError(f"{where}: ComplexItem '{sub}' is not supported: QGroundControl expands "
                               "surveys, corridor scans and structure scans into simple items only when it "
                               "uploads them; upload the plan with QGC, or flatten it first")
    if kind != "SimpleItem":
        raise MissionFileError(f"{where}.type: expected 'SimpleItem' or 'ComplexItem', got {kind!r}")
    for key in ("command", "frame", "params"):
        if key not in item:
            raise MissionFileError(f"{where}: missing key '{key}'")
    command = _plan_int(item["command"], f"{where}.command", 0, 65535)
    frame = _plan_int(item["frame"], f"{where}.frame", 0, 255)
    if frame not in mavlink.enums["MAV_FRAME"] or frame >= mavlink.MAV_FRAME_ENUM_END:
        raise MissionFileError(f"{where}.frame: {frame} is not a MAV_FRAME")
    params = item["params"]
    if not isinstance(params, list) or len(params) != 7:
        raise MissionFileError(f"{where}.params: expected a list of 7 numbers or nulls, got {params!r}")
    p = [_plan_number(v, f"{where}.params[{i}]", allow_null=True) for i, v in enumerate(params)]
    auto = item.get("autoContinue", True)
    if not isinstance(auto, bool):
        raise MissionFileError(f"{where}.autoContinue: expected true or false, got {auto!r}")
    try:
        # QGroundControl uploads params[4] and [5] x 1e7 whatever the frame (PlanManager).
        x, y = (to_wire(v, 1e7) for v in p[4:6])
        return MissionItemInt(command, frame, p[0], p[1], p[2], p[3], x=x, y=y, z=p[6], autocontinue=int(auto))
    except ValueError as exc:
        raise MissionFileError(f"{where}: {exc}") from None


def read_plan(path: str | Path) -> MissionFile:
    """Read a QGroundControl .plan (JSON, mission version 2): its SimpleItems and plannedHomePosition.

    Null params are NaN ("unset"). ComplexItems (surveys...) are refused with a message naming
    the item. Raises MissionFileError naming the file and the item index or key.
    """
    path = Path(path)
    try:
        doc = json.loads(path.read_text(encoding="utf-8-sig"))
    except UnicodeDecodeError as exc:
        raise MissionFileError(f"{path}: not a text file ({exc.reason} at byte {exc.start})") from None
    except json.JSONDecodeError as exc:
        raise MissionFileError(f"{path}:{exc.lineno}: not valid JSON: {exc.msg}") from None
    except RecursionError:
        raise MissionFileError(f"{path}: JSON nested too deeply to be a plan") from None
    if not isinstance(doc, dict):
        raise MissionFileError(f"{path}: expected a JSON object at the top level")
    if doc.get("fileType") != "Plan":
        raise MissionFileError(f"{path}: fileType: expected 'Plan', got {doc.get('fileType')!r}")
    mission = doc.get("mission")
    if not isinstance(mission, dict):
        raise MissionFileError(f"{path}: missing object 'mission'")
    if mission.get("version") != 2:
        raise MissionFileError(f"{path}: mission.version: only version 2 is supported, got {mission.get('version')!r}")
    raw_items = mission.get("items")
    if not isinstance(raw_items, list):
        raise MissionFileError(f"{path}: mission.items: expected a list")
    items = [_plan_item(it, f"{path}: mission.items[{i}]") for i, it in enumerate(raw_items)]
    home = None
    planned = mission.get("plannedHomePosition")
    if planned is not None:
        where = f"{path}: mission.plannedHomePosition"
        if not isinstance(planned, list) or len(planned) != 3:
            raise MissionFileError(f"{where}: expected [latitude, longitude, altitude]")
        lat, lon, alt = (_plan_number(v, f"{where}[{i}]") for i, v in enumerate(planned))
        try:
            home = Home(lat, lon, alt)
        except ValueError as exc:
            raise MissionFileError(f"{where}: {exc}") from None
    return MissionFile(_renumbered(items), home, str(path), "plan")


def read_mission(path: str | Path, flavour: str = "spec", home_item: str = "auto") -> MissionFile:
    """Read a WPL or .plan file, told apart by content (a .plan is JSON, a WPL starts 'QGC WPL')."""
    path = Path(path)
    try:
        head = path.read_bytes()[:64].lstrip(b"\xef\xbb\xbf \t\r\n")
    except OSError as exc:
        raise MissionFileError(f"{path}: cannot read: {exc.strerror}") from None
    if head.startswith(b"{"):
        return read_plan(path)
    return read_wpl(path, flavour=flavour, home_item=home_item)
