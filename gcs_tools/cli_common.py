"""What the octo-gcs commands share: their progress log, and the vehicle, the zenoh session and
the mission as the parsed options describe them (each problem raised as octo_core.cli's
CliError for bad input, Failed for a vehicle or link that failed)."""
from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any, TextIO

import zenoh
from pymavlink.dialects.v20 import common as mavlink

from gcs_tools import mission_files as mf
from gcs_tools import missions as ms
from gcs_tools.connection import LinkError, with_instance
from gcs_tools.transfers import VehicleError, VehicleTimeout
from gcs_tools.vehicle import Vehicle
from gcs_tools.zenoh_bridge import open_session, zenoh_config
from octo_core.cli import CliError, Failed
from octo_core.geodesy import Home
from octo_core.ports import instance_port

PROG = "octo-gcs"
HOME_WAIT_S = 3.0


def log(text: str) -> None:
    """One progress line on stderr (results go to stdout)."""
    print(f"{PROG}: {text}", file=sys.stderr, flush=True)


def connect_string(args: argparse.Namespace) -> str:
    """--connect as --instance says: its port moved to instance N's port of the same role (octo_core.ports)."""
    port = args.connect.rpartition(":")[2]
    offset = instance_port(int(port), args.instance) - int(port) if port.isdigit() else args.instance
    try:
        return with_instance(args.connect, offset)
    except ValueError as exc:
        raise CliError(str(exc)) from None


def open_vehicle(args: argparse.Namespace, on_message: Callable[[Any], None] | None = None,
                 heartbeat: bool = True) -> Vehicle:
    """The vehicle of --connect/--sysid, once its first HEARTBEAT has come (logged)."""
    connect = connect_string(args)
    try:
        vehicle = Vehicle(connect, target_system=args.sysid, source_system=args.source_sysid,
                          heartbeat=heartbeat, on_message=on_message)
    except LinkError as exc:
        raise Failed(str(exc)) from None
    try:
        report = vehicle.wait_heartbeat(args.heartbeat_timeout)
    except VehicleTimeout as exc:
        vehicle.close()
        raise Failed(str(exc)) from None
    log(f"vehicle {report.system_id} on {connect}: {report.mode}, {'armed' if report.armed else 'disarmed'}")
    return vehicle


def zenoh_session(args: argparse.Namespace) -> zenoh.Session:
    """A zenoh session as the --zenoh-* options configure it."""
    try:
        return open_session(zenoh_config(args.zenoh_mode, args.zenoh_connect, args.zenoh_listen,
                                         args.zenoh_multicast, args.zenoh_config))
    except (ValueError, OSError) as exc:
        raise CliError(str(exc)) from None


def read_mission_file(path: str, args: argparse.Namespace) -> mf.MissionFile:
    """A WPL or .plan file read with --flavour and --home-item."""
    try:
        return mf.read_mission(path, flavour=args.flavour, home_item=args.home_item)
    except mf.MissionFileError as exc:
        raise CliError(str(exc)) from None


def print_items(items: Sequence[ms.MissionItemInt], stream: TextIO | None = None) -> None:
    for it in items:
        print(it.describe(), file=stream or sys.stdout)


def build_mission(case: str, args: argparse.Namespace, home: Home) -> list[ms.MissionItemInt]:
    """The paper mission `case` from parsed options (None = the builder's default)."""
    step_only, circle_only = ("north", "east", "hold_s"), ("radius", "period", "turns", "centre_north", "centre_east")
    wrong = [n for n in (circle_only if case == "step" else step_only) if getattr(args, n, None) is not None]
    if wrong:
        raise CliError(f"--{wrong[0].replace('_', '-')} does not apply to the {case} mission")
    names = ("altitude", "yaw_deg", *(step_only if case == "step" else circle_only))
    kw = {n: getattr(args, n) for n in names if getattr(args, n, None) is not None}
    try:
        build = ms.step_mission if case == "step" else ms.circle_mission
        return build(**kw, frame=args.frame, home=home)
    except ValueError as exc:
        raise CliError(str(exc)) from None


def vehicle_home(vehicle: Vehicle) -> Home | None:
    """The vehicle's home from HOME_POSITION (asked for if it has not come yet), or None."""
    if vehicle.state.home is None:
        try:
            vehicle.request_message(mavlink.MAVLINK_MSG_ID_HOME_POSITION)
            vehicle.wait_for(lambda _m: vehicle.state.home is not None, HOME_WAIT_S, "HOME_POSITION")
        except VehicleError:
            return None
    home = vehicle.state.home
    return None if home is None else Home(*home)


def upload(vehicle: Vehicle, items: Sequence[ms.MissionItemInt]) -> None:
    """Upload the mission, logging how long it took."""
    start = time.monotonic()
    t = vehicle.upload_mission(items)
    log(f"uploaded {len(items)} items in {time.monotonic() - start:.2f} s ({t.requests} requests)")
