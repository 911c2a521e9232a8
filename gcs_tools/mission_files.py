"""Mission files: QGC WPL 110 (and 120) text files and QGroundControl .plan (JSON) files.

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
from collections.abc import Sequence
from dataclasses import dataclass
from decimal import ROUND_DOWN, ROUND_HALF_EVEN, Decimal, DecimalException, InvalidOperation
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from gcs_tools.missions import INT32_MAX, INT32_MIN, MissionItemInt, numbered, to_wire
from octo_core.geodesy import DEFAULT_HOME, Home
from octo_core.mission_wire import xy_scale

FLAVOURS = ("spec", "qgc", "mavproxy")
HOME_ITEM_CHOICES = ("auto", "yes", "no")


class MissionFileError(ValueError):
    """A malformed mission file; the message names the file and the line (WPL) or item/key (.plan)."""


def has_location(command: int) -> bool:
    """Whether the MAV_CMD metadata says x/y are a position (MAVProxy's rule for scaling them)."""
    entry = mavlink.enums["MAV_CMD"].get(command)
    return bool(getattr(entry, "has_location", False)) if entry is not None else False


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
        lines.append("\t".join(["0", "1", "0", str(mavlink.MAV_CMD_NAV_WAYPOINT), "0", "0", "0", "0",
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
        return int(fields_[0]) == 0 and int(fields_[2]) == mavlink.MAV_FRAME_GLOBAL and int(float(fields_[3])) == 16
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
