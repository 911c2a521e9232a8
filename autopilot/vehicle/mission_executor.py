"""Mission items and flight-mode actions → the controller's references (with derivatives).

An item, or a mode's action (takeoff, land, RTL, hold, reposition), becomes a list of
phases run one after another. A phase begins at the first control tick it is active, from
the reference the previous one ended with, so every item's time counts from its own start
(OCTO_STEP's hold and OCTO_CIRCLE's t are measured from there, as the flight core measures
them from t = 0). Smooth phases are the C2 segments of `segments`; the paper's items are
the flight core's references verbatim. The phases themselves: autopilot.vehicle.phases.

| item | phases | MISSION_ITEM_REACHED |
| --- | --- | --- |
| NAV_WAYPOINT | move (cruise speed) to x,y,z, yaw p4; hold p1 s | on arrival (ref at rest there, vehicle within p2 m) |
| NAV_TAKEOFF | move vertically to altitude z (climb speed) | on arrival |
| NAV_LOITER_TIME | move to x,y,z (NaN/0,0: here); hold p1 s | on arrival |
| NAV_LOITER_TURNS | move to the circle, p1 turns of radius p3 (sign = direction) | at the end of the turns |
| NAV_LAND | move to x,y (NaN/0,0: here); descend at land speed until landed | on touchdown |
| NAV_RETURN_TO_LAUNCH | climb to RTL_ALT if lower, move above home, descend | on touchdown |
| DO_CHANGE_SPEED | p1 0/1 cruise, 2 climb, 3 descent speed := p2 (−1/−2: unchanged) | at once |
| OCTO_STEP (31000) | the reference jumps to x,y,z, yaw p4, zero derivatives, for p1 s | at its end |
| OCTO_CIRCLE (31001) | CircleReference (r p1, P p2) about x,y at z for p3 turns, yaw p4 | at its end |
"""
from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from autopilot.vehicle import segments
from autopilot.vehicle.mission import MissionItem
from autopilot.vehicle.phases import (
    Context,
    Descend,
    FixedTrajectory,
    LoiterTurns,
    Move,
    Phase,
    SetSpeed,
    Wait,
    loiter_radius,
    target_ned,
    yaw_or,
)
from octo_core.mission_wire import MAV_CMD_OCTO_CIRCLE, MAV_CMD_OCTO_STEP


def land_phases(x_deg_or_m: float = math.nan, y: float = math.nan, frame: int = mavlink.MAV_FRAME_MISSION,
                yaw_deg: float = math.nan) -> list[Phase]:
    """Move to x,y (NaN: here) at the current height, then descend until landed."""
    item = MissionItem(0, frame, mavlink.MAV_CMD_NAV_LAND, param4=yaw_deg, x=x_deg_or_m, y=y, z=math.nan)
    return [Move(lambda ref, ctx: target_ned(item, ctx.ltp, ref, use_z=False), yaw_deg), Descend()]


def rtl_phases() -> list[Phase]:
    """Climb to RTL_ALT if lower, fly above home, land there."""
    def climb(ref: np.ndarray, ctx: Context) -> np.ndarray:
        return np.array([ref[0], ref[1], min(float(ref[2]), -ctx.settings.rtl_altitude)])

    def home(ref: np.ndarray, ctx: Context) -> np.ndarray:
        return np.array([0.0, 0.0, ref[2]])

    return [Move(climb), Move(home), Descend()]


def takeoff_phases(altitude_m: Callable[[Context], float], yaw_deg: float = math.nan,
                   item: MissionItem | None = None) -> list[Phase]:
    """Climb straight up (or to the item's x,y) to `altitude_m` above home."""
    def target(ref: np.ndarray, ctx: Context) -> np.ndarray:
        p = ref[0:3] if item is None else target_ned(item, ctx.ltp, ref, use_z=False)
        return np.array([p[0], p[1], -altitude_m(ctx)])

    return [Move(target, yaw_deg, accept=None, reached=True)]


def item_phases(item: MissionItem) -> list[Phase]:
    """The phases that fly one mission item (see the module table)."""
    c = item.command

    def to_item(ref: np.ndarray, ctx: Context) -> np.ndarray:
        return target_ned(item, ctx.ltp, ref)

    if c == mavlink.MAV_CMD_NAV_WAYPOINT:
        hold = 0.0 if math.isnan(item.param1) else item.param1
        return [Move(to_item, item.param4, accept=_accept(item.param2), reached=True), Wait(hold)]
    if c == mavlink.MAV_CMD_NAV_LOITER_TIME:
        return [Move(to_item, accept=_accept(math.nan), reached=True), Wait(item.param1)]
    if c == mavlink.MAV_CMD_NAV_LOITER_TURNS:
        def entry(ref: np.ndarray, ctx: Context) -> np.ndarray:
            centre = target_ned(item, ctx.ltp, ref)
            r = abs(loiter_radius(item.param3, ctx))
            off = np.hypot(ref[0] - centre[0], ref[1] - centre[1])
            ang = math.atan2(ref[1] - centre[1], ref[0] - centre[0]) if off > 1e-6 else 0.0
            return centre + np.array([r * math.cos(ang), r * math.sin(ang), 0.0])

        return [Move(entry), LoiterTurns(to_item, item.param3, item.param1)]
    if c == mavlink.MAV_CMD_NAV_TAKEOFF:
        def altitude(ctx: Context) -> float:
            return -float(target_ned(item, ctx.ltp, np.zeros(12))[2])
        return takeoff_phases(altitude, item.param4, item)
    if c == mavlink.MAV_CMD_NAV_LAND:
        return land_phases(item.x, item.y, item.frame, item.param4)
    if c == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
        return rtl_phases()
    if c == mavlink.MAV_CMD_DO_CHANGE_SPEED:
        return [SetSpeed(item.param1, item.param2)]
    if c == MAV_CMD_OCTO_STEP:
        def step(ref: np.ndarray, ctx: Context) -> segments.Hold:
            p = target_ned(item, ctx.ltp, ref)
            return segments.Hold(segments.packed(p, yaw=yaw_or(item.param4, ref)))
        return [FixedTrajectory(step, item.param1)]
    if c == MAV_CMD_OCTO_CIRCLE:
        def circle(ref: np.ndarray, ctx: Context) -> segments.CircleAbout:
            centre = target_ned(item, ctx.ltp, ref)
            return segments.CircleAbout(float(centre[0]), float(centre[1]), float(centre[2]), item.param1,
                                        item.param2, item.param3, yaw_or(item.param4, ref))
        return [FixedTrajectory(circle, item.param3 * item.param2)]
    raise ValueError(f"no executor for command {c}")


def _accept(radius: float) -> Callable[[Context], float]:
    """Acceptance radius of a waypoint: p2, or MIS_ACC_RAD when p2 is 0 or NaN."""
    if math.isnan(radius) or radius <= 0.0:
        return lambda ctx: ctx.settings.acceptance_radius
    return lambda ctx: float(radius)


@dataclass
class Program:
    """Phases run in order; the current one begins at its first `reference` call."""

    phases: list[Phase]
    index: int = 0
    started: bool = False
    done: bool = False

    @property
    def phase(self) -> Phase | None:
        return self.phases[self.index] if self.index < len(self.phases) else None

    def reference(self, t: float, ref: np.ndarray, ctx: Context) -> np.ndarray:
        """This tick's reference (`ref` is the previous tick's)."""
        ph = self.phase
        if ph is None:
            return ref
        if not self.started:
            ph.begin(t, ref, ctx)
            self.started = True
        return ph.reference(t)

    def advance(self, t: float, ctx: Context) -> list[Phase]:
        """After a tick: the phases that finished (at most the current one)."""
        ph = self.phase
        if ph is None or not self.started or not ph.finished(t, ctx):
            return []
        self.index += 1
        self.started = False
        self.done = self.index >= len(self.phases)
        return [ph]


class MissionExecutor:
    """Runs the stored mission item by item, reporting reached items, current-item changes and the end.

    Callbacks: `on_current(seq)` when the current item changes, `on_reached(seq)` per item
    (MISSION_ITEM_REACHED), `on_complete()` after the last item.
    """

    def __init__(self, items: Sequence[MissionItem], first: int, on_current: Callable[[int], None],
                 on_reached: Callable[[int], None], on_complete: Callable[[], None]) -> None:
        self.items = tuple(items)
        self.on_current = on_current
        self.on_reached = on_reached
        self.on_complete = on_complete
        self.complete = False
        self._start_item(first)

    def _start_item(self, seq: int) -> None:
        self.seq = seq
        self.program = Program(item_phases(self.items[seq]))
        self._reported = False
        self.on_current(seq)

    @property
    def descending(self) -> bool:
        ph = self.program.phase
        return ph is not None and ph.descending and self.program.started

    def reference(self, t: float, ref: np.ndarray, ctx: Context) -> np.ndarray:
        return self.program.reference(t, ref, ctx)

    def advance(self, t: float, ctx: Context) -> None:
        """After a tick: report, and move to the next item when this one is done."""
        if self.complete:
            return
        for ph in self.program.advance(t, ctx):
            if ph.reached and not self._reported:
                self._reported = True
                self.on_reached(self.seq)
        if self.program.done:
            if not self._reported:
                self.on_reached(self.seq)
            if self.seq + 1 < len(self.items):
                self._start_item(self.seq + 1)
            else:
                self.complete = True
                self.on_complete()
