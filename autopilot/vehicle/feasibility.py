"""Mission feasibility: what a whole mission needs besides valid items, as PX4's
MissionFeasibilityChecker (src/modules/navigator/MissionFeasibility/FeasibilityChecker.cpp).

Checked on upload (before the new mission replaces the stored one, so a refusal leaves the
old one intact) and again before the vehicle flies it from the ground (pre-arm check 4,
MISSION_START, DO_SET_MODE AUTO.MISSION), each failure with its MAV_MISSION_RESULT and
STATUSTEXT (docs/GCS_LINK.md):

- a target more than MAX_RANGE_M from home or above MAX_ALTITUDE_M: INVALID_PARAM5_X /
  INVALID_PARAM7, "Mission rejected: item N out of range";
- an item below home (relative altitude < 0, AMSL below home, local z > 0; the ground is the
  plane at home's altitude here): INVALID_PARAM7, "Mission rejected: item N below home (A m)";
- the first item with a position farther than MIS_DIST_1WP from home (PX4's check; <= 0
  off): INVALID_PARAM5_X, "First waypoint too far away: Dm, M max" (PX4's text);
- landed, the first item flown (DO_CHANGE_SPEED aside) is NAV_LAND or RTL: INVALID,
  "Mission rejected: starts with landing" (PX4's text);
- landed, the first item flown does not leave the ground, i.e. it is lower than its
  acceptance radius (p2 or MIS_ACC_RAD) plus the land detector's takeoff height 0.15 m, so it
  could be "reached" on the ground (PX4 asks a takeoff for its acceptance radius + 1 m):
  INVALID_PARAM7, "Mission rejected: item N at A m, no takeoff", "First item must climb to
  H m: add NAV_TAKEOFF", and for a home row as item 0 "Item 0 is a home row? Use --flavour
  mavproxy". A home row followed by a NAV_TAKEOFF (an ArduPilot-style file as MAVProxy's
  `wp load` uploads it) passes: item 0 is reached where the vehicle stands, then it climbs.

PX4 only warns about items below home (its vehicles may fly into valleys); here the ground is
the home plane, so such an item cannot be flown. A mission that does not take off is refused
rather than given an inserted takeoff to MIS_TKO_ALT: what is stored is what was uploaded
(downloads and MISSION_CURRENT's seq stay the sender's), and the case this catches, a ground
station's home row uploaded as item 0 (a NAV_WAYPOINT at home's ground), would after an
inserted takeoff fly back down to the ground; the refusal says what to change instead.
"""
from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from autopilot.vehicle.failsafe import TAKEOFF_HEIGHT_M
from autopilot.vehicle.mission import (
    GLOBAL_AMSL_FRAMES,
    GLOBAL_RELATIVE_FRAMES,
    LOCAL_FRAMES,
    MAX_ALTITUDE_M,
    MAX_RANGE_M,
    MissionItem,
    Verdict,
)
from autopilot.vehicle.phases import FlightSettings, target_ned
from octo_core.geodesy import LocalTangentPlane

NO_POSITION = frozenset((mavlink.MAV_CMD_DO_CHANGE_SPEED, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH))
LANDINGS = frozenset((mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH))
HOME_ROW_M = 1.0  # item 0 within this of home's ground, in the AMSL frame: a ground station's home row


ACCEPTED = Verdict(mavlink.MAV_MISSION_ACCEPTED)


def check_mission(items: Sequence[MissionItem], ltp: LocalTangentPlane, settings: FlightSettings,
                  landed: bool, first: int = 0) -> Verdict:
    """The first failing check for `items` flown from item `first` (see the module table)."""
    origin = np.zeros(12)
    targets: list[np.ndarray | None] = []
    for item in items:
        if item.command in NO_POSITION:
            targets.append(None)
            continue
        p = target_ned(item, ltp, origin, use_z=item.command != mavlink.MAV_CMD_NAV_LAND)
        targets.append(p)
        if math.hypot(p[0], p[1]) > MAX_RANGE_M:
            return Verdict(mavlink.MAV_MISSION_INVALID_PARAM5_X, (f"Mission rejected: item {item.seq} out of range",))
        if -p[2] > MAX_ALTITUDE_M:
            return Verdict(mavlink.MAV_MISSION_INVALID_PARAM7, (f"Mission rejected: item {item.seq} out of range",))
        altitude = _altitude(item, ltp)
        if item.command != mavlink.MAV_CMD_NAV_LAND and altitude < 0.0:
            return Verdict(mavlink.MAV_MISSION_INVALID_PARAM7,
                           (f"Mission rejected: item {item.seq} below home ({altitude:.2f} m)",))
    limit = settings.first_waypoint_max_m
    p1 = next((p for p in targets if p is not None), None)
    if limit > 0.0 and p1 is not None and math.hypot(p1[0], p1[1]) >= limit:  # PX4: within means < limit
        return Verdict(mavlink.MAV_MISSION_INVALID_PARAM5_X,
                       (f"First waypoint too far away: {math.hypot(p1[0], p1[1]):.0f}m, {limit:.0f} max",))
    return _takeoff(items, targets, ltp, settings, first) if landed else ACCEPTED


def _altitude(item: MissionItem, ltp: LocalTangentPlane) -> float:
    """The item's altitude above home as its frame gives it (NaN: unset). Not the target's NED
    down: the tangent plane falls away from the globe (0.3 m at 2 km), and "above home" here
    means what the item says, as PX4 compares altitudes."""
    if item.frame in GLOBAL_AMSL_FRAMES:
        return item.z - ltp.home.alt_m
    if item.frame in GLOBAL_RELATIVE_FRAMES:
        return item.z
    return -item.z if item.frame in LOCAL_FRAMES else math.nan


def _takeoff(items: Sequence[MissionItem], targets: list[np.ndarray | None], ltp: LocalTangentPlane,
             settings: FlightSettings, first: int) -> Verdict:
    """From the ground, the first item flown (DO_CHANGE_SPEED aside) must leave it."""
    flown = [i for i in range(first, len(items)) if items[i].command != mavlink.MAV_CMD_DO_CHANGE_SPEED]
    if not flown:
        return ACCEPTED
    seq = flown[0]
    if (seq == 0 and _home_row(items[0], targets[0]) and len(flown) > 1
            and items[flown[1]].command == mavlink.MAV_CMD_NAV_TAKEOFF):
        seq = flown[1]  # a home row, then a takeoff: item 0 is reached where it stands
    item = items[seq]
    if item.command in LANDINGS:
        return Verdict(mavlink.MAV_MISSION_INVALID, ("Mission rejected: starts with landing",))
    needed = _acceptance(item, settings) + TAKEOFF_HEIGHT_M  # reached only once the takeoff is detected
    altitude = _altitude(item, ltp)
    altitude = 0.0 if math.isnan(altitude) else altitude  # unset: where it is, on the ground
    if altitude >= needed:
        return ACCEPTED
    texts = [f"Mission rejected: item {seq} at {altitude:.2f} m, no takeoff",
             f"First item must climb to {needed:.2f} m: add NAV_TAKEOFF"]
    if seq == 0 and _home_row(item, targets[0]):
        texts.append("Item 0 is a home row? Use --flavour mavproxy")
    return Verdict(mavlink.MAV_MISSION_INVALID_PARAM7, tuple(texts))


def _acceptance(item: MissionItem, settings: FlightSettings) -> float:
    """The item's acceptance radius: NAV_WAYPOINT p2 when positive, else MIS_ACC_RAD."""
    p2 = item.param2
    if item.command == mavlink.MAV_CMD_NAV_WAYPOINT and math.isfinite(p2) and p2 > 0.0:
        return p2
    return settings.acceptance_radius


def _home_row(item: MissionItem, p: np.ndarray | None) -> bool:
    """A NAV_WAYPOINT at home's ground in the AMSL frame: the home line of a WPL file (ArduPilot's
    convention) that MAVProxy's `wp load` uploads as item 0."""
    return (item.command == mavlink.MAV_CMD_NAV_WAYPOINT and item.frame in GLOBAL_AMSL_FRAMES and p is not None
            and float(np.linalg.norm(p[0:3])) <= HOME_ROW_M)
