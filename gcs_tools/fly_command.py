"""octo-gcs fly: the whole flight of one mission, as a ground script flies it.

Connect and wait for the vehicle, upload the mission, wait until it is armable, arm (an arm
refused for a reason that passes by itself is tried again, `arm_retrying`), start, follow the
progress until the mission completes, wait for the landing, disarm. Exit 0 only when the
mission completed; a failure after arming brings the vehicle down (`_land_after_failure`).
"""
from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from typing import Any, TextIO

from pymavlink.dialects.v20 import common as mavlink

from gcs_tools import missions as ms
from gcs_tools.cli_common import (
    PROG,
    build_mission,
    connect_string,
    log,
    open_vehicle,
    print_items,
    read_mission_file,
    upload,
    vehicle_home,
    zenoh_session,
)
from gcs_tools.transfers import CommandError, VehicleError, VehicleTimeout
from gcs_tools.vehicle import ProgressEvent, Vehicle
from gcs_tools.zenoh_bridge import TelemetryBridge
from octo_core.cases import PAPER_CASES
from octo_core.cli import CliError, Failed
from octo_core.geodesy import DEFAULT_HOME

PROGRESS_INTERVAL_S = 0.25
LANDING_COMMANDS = (mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH)
ARMABLE_TIMEOUT_S = 30.0  # a vehicle still starting up (no state yet) is not armable: wait for it
ARM_TRIES = 4  # an arm refused for a transient reason is tried again, this many tries in all ...
ARM_RETRY_WINDOW_S = 30.0  # ... within this long after the first
ARMING_DENIED = "Arming denied: "  # the autopilot's refusal, then its pre-arm failures joined by ", "
TRANSIENT_PREARM_FAILURES = frozenset(("no fresh state", "state invalid"))  # Commander.prearm_failures that
# pass by themselves once the autopilot's loop has caught up (a first-run compile pause, a busy machine)
BUILDER_OPTIONS = ("north", "east", "hold_s", "radius", "period", "turns", "centre_north", "centre_east",
                   "altitude", "yaw_deg")


class FlyProgress:
    """Progress of a flight: event lines, and on a terminal a `\\r`-updated status line."""

    def __init__(self, vehicle: Vehicle, items: Sequence[ms.MissionItemInt], stream: TextIO | None = None) -> None:
        self.vehicle = vehicle
        self.items = items
        self.stream = stream or sys.stderr
        self.tty = self.stream.isatty()
        self.start = time.monotonic()
        self.last = 0.0
        self.dirty = False

    def line(self) -> str:
        s = self.vehicle.state
        seq = s.mission_seq
        item = (f"item {seq + 1}/{len(self.items)} {self.items[seq].name}"
                if seq is not None and seq < len(self.items) else "item -")
        alt = "-" if s.altitude_m is None else f"{s.altitude_m:6.2f} m"
        t_sim = "-" if s.t_sim_s is None else f"{s.t_sim_s:7.2f} s"
        return (f"  {item:<24} {s.mode:<14} {'armed' if s.armed else 'disarmed':<8} "
                f"alt {alt}  sim {t_sim}  wall {time.monotonic() - self.start:6.1f} s")

    def event(self, ev: Any) -> None:
        self._clear()
        print(f"{PROG}: {ev.text}", file=self.stream, flush=True)

    def tick(self, _msg: Any = None) -> None:
        now = time.monotonic()
        if self.tty and now - self.last >= PROGRESS_INTERVAL_S:
            self.last = now
            self.stream.write("\r" + self.line())
            self.stream.flush()
            self.dirty = True

    def _clear(self) -> None:
        if self.dirty:
            self.stream.write("\r\x1b[2K")
            self.dirty = False

    def close(self) -> None:
        self._clear()
        self.stream.flush()


def _paper_mission(args: argparse.Namespace, vehicle: Vehicle) -> list[ms.MissionItemInt]:
    """The step or circle mission in the global frame, placed about the vehicle's home."""
    home = vehicle_home(vehicle)
    if home is None:
        raise Failed("the vehicle sent no HOME_POSITION, which --frame global needs")
    return build_mission(args.mission, args, home)


def cmd_fly(args: argparse.Namespace) -> int:
    # Bad options or a bad file fail before the vehicle is touched.
    if args.mission in PAPER_CASES:
        items = build_mission(args.mission, args, DEFAULT_HOME)
    else:
        given = [n for n in BUILDER_OPTIONS if getattr(args, n) is not None]
        if given:
            raise CliError(f"--{given[0].replace('_', '-')} applies to the step and circle missions, not to a file")
        items = read_mission_file(args.mission, args).items
        if not items:
            raise CliError(f"{args.mission}: no mission items to fly")
    deadline = time.monotonic() + args.timeout
    session = bridge = None
    if args.bridge:
        session = zenoh_session(args)
        bridge = TelemetryBridge(session, endpoint=connect_string(args), sysid=args.sysid, log=log)
    vehicle = None
    armed_by_us = False
    try:
        vehicle = open_vehicle(args, on_message=bridge.handle if bridge else None)
        if bridge is not None:
            vehicle.listeners.append(lambda _m: bridge.tick())
        if vehicle.state.armed:
            raise Failed("the vehicle is armed already: land and disarm it before flying a new mission")
        if args.mission in PAPER_CASES and args.frame == "global":
            items = _paper_mission(args, vehicle)
        progress = FlyProgress(vehicle, items)
        vehicle.listeners.append(progress.tick)
        print_items(items, sys.stderr)
        upload(vehicle, items)
        try:
            vehicle.wait_armable(min(ARMABLE_TIMEOUT_S, max(0.1, deadline - time.monotonic())))
        except VehicleTimeout as exc:  # the vehicle decides, and its refusal says why
            log(f"{exc}: arming anyway, for the vehicle's own answer")
        arm_retrying(vehicle, deadline)
        armed_by_us = True
        vehicle.wait_armed(True, 5.0)
        vehicle.start_mission()
        log("mission started")
        try:
            vehicle.follow_mission(len(items), max(0.0, deadline - time.monotonic()), progress.event)
            progress.event(ProgressEvent("complete", "mission complete; waiting for the landing"))
            on_ground = vehicle.state.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND
            if items[-1].command not in LANDING_COMMANDS and not on_ground:
                vehicle.land()  # a mission that ends in the air: bring the vehicle down
                progress.event(ProgressEvent("land", "commanded NAV_LAND (the mission ends in the air)"))
            vehicle.wait_landed(max(1.0, deadline - time.monotonic()))
            if vehicle.state.armed:
                vehicle.disarm()
                vehicle.wait_armed(False, 5.0)
        finally:
            progress.close()
        armed_by_us = False
        log("landed and disarmed")
        print(f"mission of {len(items)} items completed")
        return 0
    except VehicleError as exc:
        if armed_by_us and vehicle is not None:
            _land_after_failure(vehicle)
        raise Failed(str(exc)) from None
    except KeyboardInterrupt:
        if armed_by_us and vehicle is not None:
            _land_after_failure(vehicle)
        raise
    finally:
        if vehicle is not None:
            vehicle.close()
        if bridge is not None:
            bridge.close()
        if session is not None:
            session.close()


def transient_refusal(exc: CommandError) -> bool:
    """An arm refused for what passes by itself: TEMPORARILY_REJECTED, or only transient pre-arm failures."""
    if exc.result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED:
        return True
    if not exc.reason.startswith(ARMING_DENIED):
        return False
    return set(exc.reason.removeprefix(ARMING_DENIED).split(", ")) <= TRANSIENT_PREARM_FAILURES


def arm_retrying(vehicle: Vehicle, deadline: float) -> None:
    """Arm; an arm refused for a transient reason (the state late while the autopilot catches up)
    is tried again, ARM_TRIES in all within ARM_RETRY_WINDOW_S and the deadline, each after a
    fresh SYS_STATUS says armable; otherwise the refusal is raised, with its reason."""
    give_up = min(deadline, time.monotonic() + ARM_RETRY_WINDOW_S)
    for attempt in range(1, ARM_TRIES + 1):
        try:
            vehicle.arm()
            return
        except CommandError as exc:
            left = give_up - time.monotonic()
            if attempt == ARM_TRIES or left <= 0 or not transient_refusal(exc):
                raise
            log(f"arming refused ({exc.reason or exc.result_name}): try {attempt + 1}/{ARM_TRIES} once armable")
            try:
                vehicle.wait_armable(left, fresh=True)
            except VehicleTimeout:
                raise exc from None


def _land_after_failure(vehicle: Vehicle) -> None:
    """Best effort when the flight script gives up: disarm a vehicle still on the ground, ask
    one in the air to land."""
    try:
        if vehicle.state.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND:
            vehicle.disarm()
            log("disarmed (still on the ground)")
        else:
            vehicle.land()
            log("commanded NAV_LAND")
    except VehicleError as exc:
        log(f"could not bring the vehicle down: {exc}")
