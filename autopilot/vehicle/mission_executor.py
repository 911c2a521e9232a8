"""Mission items and flight-mode actions → the controller's references (with derivatives).

An item, or a mode's action (takeoff, land, RTL, hold, reposition), becomes a list of
phases run one after another. A phase begins at the first control tick it is active, from
the reference the previous one ended with, so every item's time counts from its own start
(OCTO_STEP's hold and OCTO_CIRCLE's t are measured from there, as the flight core measures
them from t = 0). Smooth phases are the C2 segments of `segments`; the paper's items are
the flight core's references verbatim.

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

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from autopilot.vehicle import segments
from autopilot.vehicle.mission import GLOBAL_AMSL_FRAMES, GLOBAL_FRAMES, MissionItem
from octo_core.geodesy import LocalTangentPlane
from octo_core.mission_wire import MAV_CMD_OCTO_CIRCLE, MAV_CMD_OCTO_STEP
from octo_core.state import VehicleState

TIME_EPS_S = 1e-9


@dataclass
class FlightSettings:
    """Tunables of the executor and the commander (parameters MIS_*, RTL_*, COM_*, FS_*)."""

    cruise_speed: float = 1.0        # m/s, horizontal (MIS_SPEED, DO_CHANGE_SPEED 0/1)
    climb_speed: float = 1.0         # m/s (MIS_CLIMB_SPD, DO_CHANGE_SPEED 2)
    descent_speed: float = 1.0       # m/s, descending moves (MIS_DESC_SPD, DO_CHANGE_SPEED 3)
    land_speed: float = 0.5          # m/s, final descent (MIS_LAND_SPD)
    max_accel: float = 1.5           # m/s², peak of smooth moves (MIS_MAX_ACC)
    yaw_rate: float = math.radians(45.0)  # rad/s, peak of smooth yaw changes (MIS_YAW_RATE)
    acceptance_radius: float = 0.1   # m, NAV_WAYPOINT p2 0/NaN (MIS_ACC_RAD)
    loiter_radius: float = 1.0       # m, NAV_LOITER_TURNS p3 0/NaN (MIS_LOITER_RAD)
    takeoff_altitude: float = 2.5    # m above home (MIS_TKO_ALT; MAVSDK's own default too)
    rtl_altitude: float = 5.0        # m above home (RTL_ALT)
    land_ramp_s: float = 1.0         # s, smoothstep onto the land speed
    disarm_after_land_s: float = 1.0  # s simulated, landed → disarm (COM_DISARM_LAND)
    disarm_preflight_s: float = 10.0  # s, armed without a takeoff → disarm; <= 0 off (COM_DISARM_PRFLT, PX4's 10)
    first_waypoint_max_m: float = 100.0  # m from home, first item with a position; <= 0 off (MIS_DIST_1WP)
    gcs_timeout_s: float = 5.0       # wall s without a GCS heartbeat (FS_GCS_TIMEOUT)
    gcs_action: int = 1              # 0 warn only, 1 hold then land, 2 land (FS_GCS_ACTION)
    gcs_hold_s: float = 10.0         # wall s of hold before landing (FS_GCS_HOLD)
    offboard_timeout_s: float = 1.0  # wall s without a setpoint (FS_OFFB_TIMEOUT)


@dataclass
class SpeedOverrides:
    """DO_CHANGE_SPEED's speeds over the MIS_* parameters, which it leaves alone. The spec
    (MAV_CMD_DO_CHANGE_SPEED): "The value persists until it is overridden or there is a mode
    change"; speed −1 changes nothing, −2 returns to the default (here: the parameter)."""

    cruise_speed: float | None = None
    climb_speed: float | None = None
    descent_speed: float | None = None

    def set(self, kind: float, speed: float) -> None:
        """p1 kind (0/1 or NaN: cruise, 2 climb, 3 descent), p2 speed in m/s (> 0, −1 or −2)."""
        name = ("climb_speed" if kind == 2 else "descent_speed" if kind == 3 else "cruise_speed")
        if speed == -2.0:
            setattr(self, name, None)
        elif speed > 0.0:
            setattr(self, name, speed)

    def clear(self) -> None:
        self.cruise_speed = self.climb_speed = self.descent_speed = None

    def applied_to(self, settings: FlightSettings) -> FlightSettings:
        """The settings as flown: `settings` itself, or a copy with the overridden speeds."""
        if self.cruise_speed is None and self.climb_speed is None and self.descent_speed is None:
            return settings  # the usual case, read every tick: no copy
        changed = {k: v for k, v in vars(self).items() if v is not None}
        return dataclasses.replace(settings, **changed)


@dataclass
class Context:
    """What phases may look at: the latest state, landed flag, the parameters, geometry,
    DO_CHANGE_SPEED's overrides and the ground's down (where the vehicle last stood; None
    before it has); `settings` is what to fly by (the two combined)."""

    state: VehicleState
    landed: bool
    parameters: FlightSettings
    ltp: LocalTangentPlane
    speeds: SpeedOverrides = dataclasses.field(default_factory=SpeedOverrides)
    ground_down: float | None = None

    @property
    def settings(self) -> FlightSettings:
        return self.speeds.applied_to(self.parameters)


def rest_at(ref: np.ndarray) -> np.ndarray:
    """The reference's position and yaw with zero derivatives."""
    return segments.packed(ref[0:3], yaw=float(ref[9]))


def target_ned(item: MissionItem, ltp: LocalTangentPlane, ref: np.ndarray, *, use_z: bool = True) -> np.ndarray:
    """NED target of a positional item; NaN (or 0, 0 in a global frame) x/y, NaN z mean "as now".

    LOCAL_NED: x, y, z are north, east, down (m). Global frames: latitude, longitude (deg)
    and altitude up (m), above home for the relative frames (3, 6), AMSL for 0, 5.
    """
    here = np.array(ref[0:3], dtype=float)
    x, y, z = item.x, item.y, item.z
    unset_xy = (math.isnan(x) and math.isnan(y)) or (item.frame in GLOBAL_FRAMES and x == 0.0 and y == 0.0) \
        or item.frame == mavlink.MAV_FRAME_MISSION
    keep_z = not use_z or math.isnan(z) or item.frame == mavlink.MAV_FRAME_MISSION
    if item.frame not in GLOBAL_FRAMES:
        return np.array([here[0] if unset_xy else x, here[1] if unset_xy else y, here[2] if keep_z else z])
    home = ltp.home
    if unset_xy:
        lat, lon, alt_here = ltp.ned_to_geodetic(here)
    else:
        lat, lon = x, y
        alt_here = ltp.ned_to_geodetic(here)[2]
    if keep_z:
        alt = alt_here
    else:
        alt = z if item.frame in GLOBAL_AMSL_FRAMES else home.alt_m + z
    return ltp.geodetic_to_ned(lat, lon, alt)


def _yaw_or(deg: float, ref: np.ndarray) -> float:
    return float(ref[9]) if math.isnan(deg) else math.radians(deg)


class Phase:
    """One stretch of reference; `begin` at its first tick, `finished` checked after each tick."""

    reached = False  # finishing this phase means the item is reached
    descending = False  # a landing descent (EXTENDED_SYS_STATE: LANDING)

    def begin(self, t: float, ref: np.ndarray, ctx: Context) -> None:
        self.t0 = t
        self.segment: segments.Hold | segments.Quintic | segments.Descent | segments.CircleAbout \
            | segments.LoiterCircle = self.build(ref, ctx)

    def build(self, ref: np.ndarray, ctx: Context):  # pragma: no cover - abstract
        raise NotImplementedError

    def reference(self, t: float) -> np.ndarray:
        return self.segment.at(t - self.t0)

    def finished(self, t: float, ctx: Context) -> bool:
        return t - self.t0 >= self.segment.duration - TIME_EPS_S


class Move(Phase):
    """Smooth move (quintic, C2) to a target; finished when at rest there and the vehicle is within
    `accept(ctx)` m of it (None: no position check)."""

    def __init__(self, target: Callable[[np.ndarray, Context], np.ndarray], yaw_deg: float = math.nan,
                 accept: Callable[[Context], float] | None = None, reached: bool = False) -> None:
        self.target_fn = target
        self.yaw_deg = yaw_deg
        self.accept = accept
        self.reached = reached

    def build(self, ref: np.ndarray, ctx: Context) -> segments.Quintic:
        s = ctx.settings
        p1 = self.target_fn(ref, ctx)
        self.target = p1
        yaw1 = _yaw_or(self.yaw_deg, ref)
        dz = float(p1[2] - ref[2])
        vertical = s.descent_speed if dz > 0 else s.climb_speed
        horizontal = math.hypot(p1[0] - ref[0], p1[1] - ref[1])
        dist = math.hypot(horizontal, dz)
        # one speed for the straight line: the cruise speed, limited so the vertical part keeps its own
        speed = s.cruise_speed if dist == 0.0 else min(
            s.cruise_speed * dist / max(horizontal, 1e-12), vertical * dist / max(abs(dz), 1e-12))
        T = segments.quintic_duration(ref, p1, yaw1, speed, s.max_accel, s.yaw_rate)
        return segments.Quintic(ref, p1, yaw1, T)

    def finished(self, t: float, ctx: Context) -> bool:
        if not super().finished(t, ctx):
            return False
        return self.accept is None or \
            float(np.linalg.norm(ctx.state.position_ned - self.target)) <= self.accept(ctx)


class Wait(Phase):
    """Hold where the previous phase ended for `seconds`."""

    def __init__(self, seconds: float, reached: bool = False) -> None:
        self.seconds = seconds
        self.reached = reached

    def build(self, ref: np.ndarray, ctx: Context) -> segments.Hold | segments.Quintic:  # HoldForever brakes
        return segments.Hold(ref)

    def finished(self, t: float, ctx: Context) -> bool:
        return t - self.t0 >= self.seconds - TIME_EPS_S


class HoldForever(Wait):
    """Hold (AUTO.LOITER, POSCTL): brake smoothly to rest, then stay."""

    def __init__(self) -> None:
        super().__init__(math.inf)

    def build(self, ref: np.ndarray, ctx: Context) -> segments.Hold | segments.Quintic:
        if not np.any(ref[3:9]) and ref[10] == 0.0 and ref[11] == 0.0:
            return segments.Hold(ref)
        s = ctx.settings
        T = segments.quintic_duration(ref, ref[0:3], float(ref[9]), s.cruise_speed, s.max_accel, s.yaw_rate)
        return segments.Quintic(ref, ref[0:3], float(ref[9]), T)


class Descend(Phase):
    """Land: straight down at the land speed, to rest at the ground when its height is known, until
    the land detector says landed."""

    descending = True

    def __init__(self, reached: bool = True) -> None:
        self.reached = reached

    def build(self, ref: np.ndarray, ctx: Context) -> segments.Descent:
        return segments.Descent(rest_at(ref), ctx.settings.land_speed, ctx.settings.land_ramp_s,
                                ctx.ground_down)

    def finished(self, t: float, ctx: Context) -> bool:
        return ctx.landed


class Trajectory(Phase):
    """A fixed trajectory (OCTO_STEP, OCTO_CIRCLE) for its duration."""

    def __init__(self, make: Callable[[np.ndarray, Context], segments.Hold | segments.CircleAbout],
                 seconds: float) -> None:
        self.make = make
        self.seconds = seconds
        self.reached = True

    def build(self, ref: np.ndarray, ctx: Context):
        return self.make(ref, ctx)

    def finished(self, t: float, ctx: Context) -> bool:
        return t - self.t0 >= self.seconds - TIME_EPS_S


class LoiterTurns(Phase):
    """NAV_LOITER_TURNS after the move to the circle (radius 0/NaN: MIS_LOITER_RAD)."""

    def __init__(self, centre: Callable[[np.ndarray, Context], np.ndarray], radius: float, turns: float) -> None:
        self.centre_fn = centre
        self.radius = radius
        self.turns = turns
        self.reached = True

    def build(self, ref: np.ndarray, ctx: Context) -> segments.LoiterCircle:
        c = self.centre_fn(ref, ctx)
        theta0 = math.atan2(ref[1] - c[1], ref[0] - c[0])
        s = ctx.settings
        return segments.LoiterCircle(np.array([c[0], c[1], ref[2]]), _loiter_radius(self.radius, ctx), self.turns,
                                     s.cruise_speed, s.max_accel, theta0, float(ref[9]))


class SetSpeed(Phase):
    """DO_CHANGE_SPEED: overrides a speed (SpeedOverrides) and finishes at once."""

    def __init__(self, kind: float, speed: float) -> None:
        self.kind = kind
        self.speed = speed
        self.reached = True

    def build(self, ref: np.ndarray, ctx: Context) -> segments.Hold:
        ctx.speeds.set(self.kind, self.speed)  # for the phases after this one, until the mode changes
        return segments.Hold(ref)

    def finished(self, t: float, ctx: Context) -> bool:
        return True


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
            r = abs(_loiter_radius(item.param3, ctx))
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
            return segments.Hold(segments.packed(p, yaw=_yaw_or(item.param4, ref)))
        return [Trajectory(step, item.param1)]
    if c == MAV_CMD_OCTO_CIRCLE:
        def circle(ref: np.ndarray, ctx: Context) -> segments.CircleAbout:
            centre = target_ned(item, ctx.ltp, ref)
            return segments.CircleAbout(float(centre[0]), float(centre[1]), float(centre[2]), item.param1,
                                        item.param2, item.param3, _yaw_or(item.param4, ref))
        return [Trajectory(circle, item.param3 * item.param2)]
    raise ValueError(f"no executor for command {c}")


def _accept(radius: float) -> Callable[[Context], float]:
    """Acceptance radius of a waypoint: p2, or MIS_ACC_RAD when p2 is 0 or NaN."""
    if math.isnan(radius) or radius <= 0.0:
        return lambda ctx: ctx.settings.acceptance_radius
    return lambda ctx: float(radius)


def _loiter_radius(radius: float, ctx: Context) -> float:
    """Signed loiter radius: p3, or MIS_LOITER_RAD (clockwise) when p3 is 0 or NaN."""
    return ctx.settings.loiter_radius if math.isnan(radius) or radius == 0.0 else float(radius)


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
