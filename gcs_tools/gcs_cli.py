"""`octo-gcs`: ground-station scripts for the octorotor autopilot over MAVLink, and zenoh telemetry.

    octo-gcs mission step|circle [options] --out FILE   write a paper mission as a QGC WPL 110 file
    octo-gcs upload FILE | download [--out FILE] | clear
    octo-gcs fly step|circle|FILE                        upload, arm, start, follow, land, disarm
    octo-gcs arm | disarm [--force] | takeoff [ALT] | land | rtl | hold | mode NAME
    octo-gcs param get NAME | set NAME VALUE | list | save FILE | load FILE
    octo-gcs bridge                                      MAVLink -> zenoh
    octo-gcs watch                                       live console of the zenoh telemetry
    octo-gcs record --out DIR                            zenoh -> timeseries.csv + metrics.json
    octo-gcs plot DIR                                    paper-style figures of a recording

The verbs (arm ... param) wait for the COMMAND_ACK (param set: the PARAM_VALUE echo), print the
result, and send no HEARTBEAT: a one-shot command is no ground station staying connected, so
its exit is no lost GCS link to the vehicle's failsafe.

Exit codes: 0 done, 1 the vehicle or the link failed (timeout, refusal, mission not completed),
2 bad input (options, files), 130 interrupted. Results go to stdout, progress to stderr.
"""
from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TextIO

import zenoh

from gcs_tools import missions as ms
from gcs_tools import param_files as pf
from gcs_tools import telemetry_schema as schema
from gcs_tools.recorder import TLOG_NAME, Recorder, TlogWriter, guess_case
from gcs_tools.vehicle import (
    AUTOPILOT_COMPONENT_ID,
    DEFAULT_CONNECT,
    SCRIPT_SYSTEM_ID,
    CommandError,
    LinkError,
    Param,
    ParamRefused,
    ProgressEvent,
    Vehicle,
    VehicleError,
    VehicleTimeout,
    open_mavlink,
    with_instance,
)
from gcs_tools.zenoh_bridge import TelemetryBridge, open_session, request_streams, run_bridge, zenoh_config
from octo_core.airframe import AirframeError, load_airframe
from octo_core.geodesy import DEFAULT_HOME, Home, parse_home
from octo_core.ports import MAX_INSTANCE, instance_port

PROG = "octo-gcs"
DEFAULT_FLY_TIMEOUT_S = 300.0
DEFAULT_HEARTBEAT_TIMEOUT_S = 30.0
HOME_WAIT_S = 3.0
PROGRESS_INTERVAL_S = 0.25
RECORD_LINGER_S = 0.2
# PX4's mode names, as HEARTBEAT.custom_mode decodes (main << 16 | sub << 24): name -> (main, sub)
PX4_MODES = {**{name: (main, 0) for main, name in schema.PX4_MAIN_MODES.items() if main != schema.PX4_MAIN_AUTO},
             **{f"AUTO.{name}": (schema.PX4_MAIN_AUTO, sub) for sub, name in schema.PX4_AUTO_SUB_MODES.items()}}
HOLD_MODE = "AUTO.LOITER"  # MAVSDK's Hold


class CliError(Exception):
    """Bad input: reported as one line, exit code 2."""


class Failed(Exception):
    """The operation did not succeed: reported as one line, exit code 1."""


def _log(text: str) -> None:
    print(f"{PROG}: {text}", file=sys.stderr, flush=True)


def _number(kind: type, ok: Callable[[Any], bool], want: str) -> Callable[[str], Any]:
    def parse(text: str) -> Any:
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be {want}, got {text!r}") from None
        if not (math.isfinite(value) and ok(value)):
            raise argparse.ArgumentTypeError(f"must be {want}, got {text!r}")
        return value
    return parse


_positive = _number(float, lambda v: v > 0, "a positive number")
_non_negative = _number(float, lambda v: v >= 0, "a number >= 0")
_finite = _number(float, lambda v: True, "a number")
_instance = _number(int, lambda v: 0 <= v <= MAX_INSTANCE, f"an integer in 0..{MAX_INSTANCE}")
_sysid = _number(int, lambda v: 1 <= v <= 255, "a system id in 1..255")


def _home(text: str) -> Home:
    try:
        return parse_home(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


# --- parsers ----------------------------------------------------------------------------------

def _mavlink_options() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(add_help=False)
    g = p.add_argument_group("MAVLink link")
    g.add_argument("--connect", metavar="CONN", default=DEFAULT_CONNECT,
                   help="pymavlink connection: udpin:HOST:PORT (listen), udpout:HOST:PORT, tcp:HOST:PORT, "
                        "or a serial device; the autopilot's API endpoint sends to 14540, its ground-station "
                        "endpoint to 14550 (default: %(default)s)")
    g.add_argument("--instance", metavar="N", type=_instance, default=0,
                   help="autopilot instance N: the --connect port becomes instance N's port of the same role "
                        "(PX4 SITL's + N for 0..9, docs/GCS_LINK.md; the ground stations' 14550 is every "
                        "instance's: there, pick one with --sysid) (default: %(default)s)")
    g.add_argument("--sysid", metavar="ID", type=_sysid, default=None,
                   help="the vehicle's MAVLink system id (default: the first autopilot heard)")
    g.add_argument("--source-sysid", metavar="ID", type=_sysid, default=SCRIPT_SYSTEM_ID,
                   help="this program's own system id: 245 for scripts as MAVSDK uses, 255 for a ground "
                        "station (default: %(default)s)")
    g.add_argument("--heartbeat-timeout", metavar="S", type=_positive, default=DEFAULT_HEARTBEAT_TIMEOUT_S,
                   help="wait at most S seconds for the vehicle's first HEARTBEAT (default: %(default)g)")
    return p


def _zenoh_options() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(add_help=False)
    g = p.add_argument_group("zenoh")
    g.add_argument("--zenoh-mode", choices=("peer", "client"), default="peer",
                   help="peer: meet other peers directly, no router needed; client: go through the "
                        "router given by --zenoh-connect (default: %(default)s)")
    g.add_argument("--zenoh-connect", metavar="ENDPOINT", action="append", default=[],
                   help="zenoh endpoint to connect to, e.g. tcp/192.168.1.10:7447 (a router or a peer); "
                        "repeatable (default: none)")
    g.add_argument("--zenoh-listen", metavar="ENDPOINT", action="append", default=[],
                   help="zenoh endpoint to listen on, e.g. tcp/0.0.0.0:7447; repeatable "
                        "(default: zenoh's, a random tcp port)")
    g.add_argument("--no-zenoh-multicast", dest="zenoh_multicast", action="store_false",
                   help="turn zenoh's multicast scouting off: meet others only through --zenoh-connect / "
                        "--zenoh-listen (default: multicast scouting on)")
    g.add_argument("--zenoh-config", metavar="FILE", default=None,
                   help="a zenoh JSON5 config file, the options above applied on top (default: none)")
    return p


def _add_step_options(p: argparse.ArgumentParser, defaults: bool) -> None:
    d = (lambda v: v) if defaults else (lambda v: None)
    g = p.add_argument_group("step mission (paper Case 1)")
    g.add_argument("--north", type=_finite, metavar="M", default=d(1.0), help="step north, m (default: 1)")
    g.add_argument("--east", type=_finite, metavar="M", default=d(1.0), help="step east, m (default: 1)")
    g.add_argument("--hold", dest="hold_s", type=_non_negative, metavar="S", default=d(ms.DEFAULT_STEP_HOLD_S),
                   help=f"hold after the step before landing, s (default: {ms.DEFAULT_STEP_HOLD_S:g})")


def _add_circle_options(p: argparse.ArgumentParser, defaults: bool) -> None:
    d = (lambda v: v) if defaults else (lambda v: None)
    g = p.add_argument_group("circle mission (paper Case 2)")
    g.add_argument("--radius", type=_positive, metavar="M", default=d(0.25), help="radius, m (default: 0.25)")
    g.add_argument("--period", type=_positive, metavar="S", default=d(10.0), help="period of one turn, s (default: 10)")
    g.add_argument("--turns", type=_positive, metavar="N", default=d(4.0), help="number of turns (default: 4)")
    g.add_argument("--centre-north", type=_finite, metavar="M", default=d(0.0), help="centre north, m (default: 0)")
    g.add_argument("--centre-east", type=_finite, metavar="M", default=d(0.0), help="centre east, m (default: 0)")


def _add_common_mission_options(p: argparse.ArgumentParser, case: str | None) -> None:
    g = p.add_argument_group("both missions")
    alt_default = {"step": 1.0, "circle": 5.0}.get(case or "")
    yaw_default = {"step": ms.PAPER_STEP_YAW_DEG, "circle": 0.0}.get(case or "")
    g.add_argument("--altitude", type=_positive, metavar="M", default=alt_default,
                   help="altitude above home, m (default: 1 for step, 5 for circle)")
    g.add_argument("--yaw", "--yaw-deg", dest="yaw_deg", type=_finite, metavar="DEG", default=yaw_default,
                   help="yaw, degrees (default: 57.29578 = 1 rad for step, 0 for circle)")
    g.add_argument("--frame", choices=("local", "global"), default="local",
                   help="local: MAV_FRAME_LOCAL_NED, exact; global: GLOBAL_RELATIVE_ALT lat/lon (1e-7 deg, "
                        "about 1 cm), which every ground station reads the same way (default: %(default)s)")


def _add_file_options(p: argparse.ArgumentParser, writing: bool) -> None:
    g = p.add_argument_group("mission file")
    g.add_argument("--flavour", choices=ms.FLAVOURS, default="spec",
                   help="how the WPL's x/y map to MISSION_ITEM_INT: spec (metres / degrees as MAVLink "
                        "defines them), qgc (x 1e7 for everything, as QGroundControl uploads), mavproxy "
                        "(as MAVProxy 1.8 uploads; no home line); see docs/MISSIONS.md (default: %(default)s)")
    if not writing:
        g.add_argument("--home-item", choices=ms.HOME_ITEM_CHOICES, default="auto",
                       help="whether the first WPL line is home: auto = when it is seq 0, frame 0, "
                            "NAV_WAYPOINT as ArduPilot tools write it (default: %(default)s)")


def build_parser() -> argparse.ArgumentParser:
    """The octo-gcs argument parser; every option's help states its default."""
    parser = argparse.ArgumentParser(
        prog=PROG, description="Ground-station scripts for the coaxial octorotor autopilot (MAVLink) "
                               "and its zenoh telemetry.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    mav, zen = _mavlink_options(), _zenoh_options()

    mission = sub.add_parser("mission", help="write the paper's step or circle mission to a WPL file",
                             description="Write the paper's Case 1 (step) or Case 2 (circle) mission as a "
                                         "QGC WPL 110 file (home at seq 0).")
    msub = mission.add_subparsers(dest="case", metavar="CASE", required=True)
    for case, text in (("step", "Case 1: OCTO_STEP to (north, east, altitude, yaw), hold, NAV_LAND"),
                       ("circle", "Case 2: OCTO_CIRCLE about the centre, NAV_LAND where it ends")):
        p = msub.add_parser(case, help=text, description=text + ".")
        (_add_step_options if case == "step" else _add_circle_options)(p, defaults=True)
        _add_common_mission_options(p, case)
        p.add_argument("--home", type=_home, metavar="LAT,LON,ALT", default=DEFAULT_HOME,
                       help="home for the WPL's home line and the global frame (default: "
                            f"{DEFAULT_HOME.lat_deg},{DEFAULT_HOME.lon_deg},{DEFAULT_HOME.alt_m:g}, PX4 SITL's)")
        _add_file_options(p, writing=True)
        p.add_argument("--out", metavar="FILE", required=True, help="the WPL file to write (required)")

    p = sub.add_parser("upload", parents=[mav], help="upload a WPL or .plan mission file",
                       description="Upload a mission file (QGC WPL 110, or a QGroundControl .plan).")
    p.add_argument("file", metavar="FILE", help="WPL or .plan file")
    _add_file_options(p, writing=False)

    p = sub.add_parser("download", parents=[mav], help="download the vehicle's mission",
                       description="Download the vehicle's mission; print it, and write it as WPL with --out.")
    p.add_argument("--out", metavar="FILE", default=None, help="write the mission as a WPL file (default: print only)")
    _add_file_options(p, writing=True)

    sub.add_parser("clear", parents=[mav], help="clear the vehicle's mission",
                   description="Clear the vehicle's mission (MISSION_CLEAR_ALL).")

    p = sub.add_parser("fly", parents=[mav, zen], help="fly step, circle or a mission file",
                       description="Connect, wait for the vehicle, upload the mission, arm, start, follow its "
                                   "progress, wait until it has landed, disarm. Exit 0 only when the mission "
                                   "completed.")
    p.add_argument("mission", metavar="step|circle|FILE", help="a paper mission or a WPL/.plan file")
    _add_step_options(p, defaults=False)
    _add_circle_options(p, defaults=False)
    _add_common_mission_options(p, None)
    _add_file_options(p, writing=False)
    p.add_argument("--timeout", type=_positive, metavar="S", default=DEFAULT_FLY_TIMEOUT_S,
                   help="give up (and command NAV_LAND) after S seconds of wall time (default: %(default)g)")
    p.add_argument("--bridge", action="store_true",
                   help="also publish the telemetry to zenoh while flying, on this same link "
                        "(default: off; a separate `octo-gcs bridge` needs a port of its own)")

    _add_verbs(sub, mav)

    p = sub.add_parser("bridge", parents=[mav, zen], help="publish MAVLink telemetry to zenoh",
                       description="Republish the autopilot's telemetry under octo/<sysid>/... on zenoh "
                                   "(docs/ZENOH.md) until interrupted.")
    p.add_argument("--duration", type=_positive, metavar="S", default=None,
                   help="stop after S seconds (default: run until interrupted)")
    p.add_argument("--stream-rate", type=_positive, metavar="HZ", default=None,
                   help="ask the vehicle for the recorded streams (position, attitude, reference, actuators, "
                        "controller) at HZ on this link, on every (re)connection (default: leave its rates)")
    p.add_argument("--link-timeout", type=_positive, metavar="S", default=3.0,
                   help="no HEARTBEAT for S seconds marks the link lost (default: %(default)g)")

    p = sub.add_parser("watch", parents=[zen], help="live console of the zenoh telemetry",
                       description="Show every vehicle's status and state from zenoh, once a second.")
    p.add_argument("--sysid", type=_sysid, metavar="ID", default=None, help="only this vehicle (default: all)")
    p.add_argument("--duration", type=_positive, metavar="S", default=None,
                   help="stop after S seconds (default: run until interrupted)")
    p.add_argument("--interval", type=_positive, metavar="S", default=1.0,
                   help="refresh period, s (default: %(default)g)")
    p.add_argument("--once", action="store_true",
                   help="print the latest status of every vehicle as JSON lines (a zenoh query) and exit; "
                        "exit 1 if none answers (default: off)")
    p.add_argument("--timeout", type=_positive, metavar="S", default=3.0,
                   help="with --once: wait S seconds for answers (default: %(default)g)")

    p = sub.add_parser("record", parents=[zen],
                       help="record zenoh telemetry as timeseries.csv + metrics.json + flight.tlog",
                       description="Record one vehicle's zenoh telemetry into DIR/timeseries.csv (the flight-core "
                                   "format, reference and state) and DIR/metrics.json, and its raw MAVLink into "
                                   "DIR/flight.tlog (QGroundControl's telemetry log format); stops at --duration, "
                                   "--until-landed, --timeout or Ctrl-C, and writes what it has.")
    p.add_argument("--out", metavar="DIR", required=True, help="output directory (required)")
    p.add_argument("--sysid", type=_sysid, metavar="ID", default=None,
                   help="the vehicle to record (default: the first one heard)")
    p.add_argument("--case", choices=("auto", "step", "circle"), default="auto",
                   help="the case the metrics assume (settle window 10 s for step, 15 s for circle); auto: "
                        "circle if the reference still moves at the end (default: %(default)s)")
    p.add_argument("--profile", default="unknown", metavar="NAME",
                   help="plant profile to note in metrics.json (default: %(default)s)")
    p.add_argument("--airframe", metavar="PATH", default=None,
                   help="airframe TOML for the rotor thrust limits (default: the packaged paper airframe)")
    p.add_argument("--time-origin", choices=("reference", "first", "none"), default="reference",
                   help="t = 0 at the first reference change (the mission's start), at the first row, or "
                        "the autopilot's own time (default: %(default)s)")
    p.add_argument("--duration", type=_positive, metavar="S", default=None,
                   help="stop S simulated seconds after the time origin (default: no limit)")
    p.add_argument("--until-landed", action="store_true",
                   help="stop when the vehicle is on the ground again after flying (default: off)")
    p.add_argument("--timeout", type=_positive, metavar="S", default=None,
                   help="stop after S seconds of wall time (default: no limit)")
    p.add_argument("--figures", action="store_true", help="also draw the paper-style figures (default: off)")

    p = sub.add_parser("plot", help="draw the paper-style figures of a recording",
                       description="Draw the paper-style figures from DIR/timeseries.csv into DIR.")
    p.add_argument("dir", metavar="DIR", help="a directory with timeseries.csv (and metrics.json)")
    p.add_argument("--case", choices=("step", "circle"), default=None,
                   help="which figures (default: the case in DIR/metrics.json)")
    p.add_argument("--out", metavar="DIR", default=None, help="where to write the PNGs (default: DIR)")
    return parser


def _mode_name(text: str) -> str:
    name = text.upper()
    if name not in PX4_MODES:
        raise argparse.ArgumentTypeError(f"unknown mode {text!r}; choose from {', '.join(PX4_MODES)}")
    return name


def _add_verbs(sub: Any, mav: argparse.ArgumentParser) -> None:
    """The ground verbs: one command each, its COMMAND_ACK (or PARAM_VALUE echo) printed."""
    ack = " Waits for the COMMAND_ACK; a refusal exits 1 with the vehicle's reason."

    def verb(name: str, text: str, more: str = "") -> argparse.ArgumentParser:
        return sub.add_parser(name, parents=[mav], help=text,
                              description=text[0].upper() + text[1:] + "." + more + ack)
    verb("arm", "arm the motors (COMPONENT_ARM_DISARM 1)",
         f" Refused only for a transient reason (no fresh state, state invalid, TEMPORARILY_REJECTED), it "
         f"is tried again once SYS_STATUS says armable: {ARM_TRIES} tries within {ARM_RETRY_WINDOW_S:g} s.")
    verb("disarm", "disarm the motors (COMPONENT_ARM_DISARM 0)").add_argument(
        "--force", action="store_true",
        help="force (p2 21196): disarm even in the air, where the vehicle falls (default: off)")
    verb("takeoff", "climb to ALT above home and hold, armed (NAV_TAKEOFF, ALT in p7)").add_argument(
        "altitude", metavar="ALT", type=_positive, nargs="?", default=None,
        help="altitude above home, m (default: the vehicle's MIS_TKO_ALT)")
    verb("land", "land where the vehicle is (NAV_LAND)")
    verb("rtl", "return to launch and land (NAV_RETURN_TO_LAUNCH)")
    verb("hold", f"stop and hold position ({HOLD_MODE}, as MAVSDK's Hold)")
    p = sub.add_parser("mode", parents=[mav], help="switch flight mode (DO_SET_MODE, PX4 mode names)",
                       description="Switch the flight mode with DO_SET_MODE, PX4 main/sub mode as "
                                   "docs/GCS_LINK.md lists them; the vehicle refuses those it does not fly "
                                   "(MANUAL, ALTCTL, ACRO, STABILIZED, RATTITUDE: no sticks)." + ack)
    p.add_argument("mode", metavar="NAME", type=_mode_name, help=f"one of {', '.join(PX4_MODES)} (any case)")

    param = sub.add_parser("param", help="get, set, list, save or load parameters",
                           description="The vehicle's parameters (PARAM_REQUEST_LIST / READ / SET). Files: "
                                       "QGroundControl's .params (tab-separated: vehicle-id component-id "
                                       "name value type) or MAVProxy's (NAME VALUE per line).")
    psub = param.add_subparsers(dest="param_command", metavar="ACTION", required=True)
    p = psub.add_parser("get", parents=[mav], help="print one parameter", description="Print NAME VALUE.")
    p.add_argument("name", metavar="NAME", help="parameter name (case as the vehicle has it)")
    p = psub.add_parser("set", parents=[mav], help="set one parameter and check the echo",
                        description="Set a parameter (PARAM_SET with the vehicle's type) and wait for the "
                                    "PARAM_VALUE echo; an echo with the old value is a refusal: exit 1 with "
                                    "the vehicle's reason.")
    p.add_argument("name", metavar="NAME", help="parameter name")
    p.add_argument("value", metavar="VALUE", type=_finite, help="the new value")
    psub.add_parser("list", parents=[mav], help="print every parameter, sorted by name",
                    description="Print every parameter as NAME VALUE, sorted by name.")
    p = psub.add_parser("save", parents=[mav], help="write every parameter to a file",
                        description="Write every parameter to FILE in QGroundControl's or MAVProxy's format.")
    p.add_argument("file", metavar="FILE", help="the file to write")
    p.add_argument("--format", choices=pf.FORMATS, default="qgc",
                   help="qgc: QGroundControl's .params (tab-separated, typed); mavproxy: MAVProxy's "
                        "`param save` (NAME VALUE) (default: %(default)s)")
    p = psub.add_parser("load", parents=[mav], help="set the parameters of a QGC or MAVProxy file",
                        description="Set the parameters in FILE (format detected). Every line is checked "
                                    "first, against the file format and the vehicle's parameter list: a bad "
                                    "line exits 2 naming it, and nothing is set. Values equal to the "
                                    "vehicle's are left alone; one refused because another must change first "
                                    "(a gain above its bound) is tried again after the others.")
    p.add_argument("file", metavar="FILE", help="a QGroundControl .params or MAVProxy parameter file")


# --- helpers ----------------------------------------------------------------------------------

def _connect_string(args: argparse.Namespace) -> str:
    """--connect as --instance says: its port moved to instance N's port of the same role (octo_core.ports)."""
    port = args.connect.rpartition(":")[2]
    offset = instance_port(int(port), args.instance) - int(port) if port.isdigit() else args.instance
    try:
        return with_instance(args.connect, offset)
    except ValueError as exc:
        raise CliError(str(exc)) from None


def _open_vehicle(args: argparse.Namespace, on_message: Callable[[Any], None] | None = None,
                  heartbeat: bool = True) -> Vehicle:
    connect = _connect_string(args)
    try:
        vehicle = Vehicle(connect, target_system=args.sysid, source_system=args.source_sysid,
                          heartbeat=heartbeat, on_message=on_message)
    except LinkError as exc:
        raise Failed(str(exc)) from None
    try:
        state = vehicle.wait_heartbeat(args.heartbeat_timeout)
    except VehicleTimeout as exc:
        vehicle.close()
        raise Failed(str(exc)) from None
    _log(f"vehicle {state.system_id} on {connect}: {state.mode}, {'armed' if state.armed else 'disarmed'}")
    return vehicle


def _zenoh_session(args: argparse.Namespace) -> zenoh.Session:
    try:
        return open_session(zenoh_config(args.zenoh_mode, args.zenoh_connect, args.zenoh_listen,
                                         args.zenoh_multicast, args.zenoh_config))
    except (ValueError, OSError) as exc:
        raise CliError(str(exc)) from None


def _read_file(path: str, args: argparse.Namespace) -> ms.MissionFile:
    try:
        return ms.read_mission(path, flavour=args.flavour, home_item=args.home_item)
    except ms.MissionFileError as exc:
        raise CliError(str(exc)) from None


def _print_items(items: Sequence[ms.MissionItem], stream: TextIO | None = None) -> None:
    for it in items:
        print(it.describe(), file=stream or sys.stdout)


def _build(case: str, args: argparse.Namespace, home: Home) -> list[ms.MissionItem]:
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


# --- subcommands ------------------------------------------------------------------------------

def cmd_mission(args: argparse.Namespace) -> int:
    items = _build(args.case, args, args.home)
    try:
        path = ms.write_wpl(args.out, items, home=args.home, flavour=args.flavour)
    except OSError as exc:
        raise CliError(f"cannot write {args.out}: {exc.strerror}") from None
    _print_items(items)
    print(f"wrote {len(items)} items to {path}")
    return 0


def _upload(vehicle: Vehicle, items: Sequence[ms.MissionItem]) -> None:
    start = time.monotonic()
    t = vehicle.upload_mission(items)
    _log(f"uploaded {len(items)} items in {time.monotonic() - start:.2f} s ({t.requests} requests)")


def cmd_upload(args: argparse.Namespace) -> int:
    mission = _read_file(args.file, args)
    vehicle = _open_vehicle(args)
    try:
        _upload(vehicle, mission.items)
    except VehicleError as exc:
        raise Failed(str(exc)) from None
    finally:
        vehicle.close()
    _print_items(mission.items)
    return 0


def _vehicle_home(vehicle: Vehicle) -> Home | None:
    """The vehicle's home from HOME_POSITION (asked for if it has not come yet), or None."""
    if vehicle.state.home is None:
        try:
            vehicle.request_message(242)
            vehicle.wait_for(lambda _m: vehicle.state.home is not None, HOME_WAIT_S, "HOME_POSITION")
        except VehicleError:
            return None
    home = vehicle.state.home
    return None if home is None else Home(*home)


def cmd_download(args: argparse.Namespace) -> int:
    vehicle = _open_vehicle(args)
    try:
        items = vehicle.download_mission()
        home = _vehicle_home(vehicle) if args.out else None
    except VehicleError as exc:
        raise Failed(str(exc)) from None
    finally:
        vehicle.close()
    _print_items(items)
    if args.out:
        try:
            ms.write_wpl(args.out, items, home=home, flavour=args.flavour)
        except OSError as exc:
            raise CliError(f"cannot write {args.out}: {exc.strerror}") from None
        print(f"wrote {len(items)} items to {args.out}"
              + ("" if home else " (no home line: the vehicle sent no HOME_POSITION)"))
    return 0


def cmd_clear(args: argparse.Namespace) -> int:
    vehicle = _open_vehicle(args)
    try:
        vehicle.clear_mission()
    except VehicleError as exc:
        raise Failed(str(exc)) from None
    finally:
        vehicle.close()
    print("mission cleared")
    return 0


class FlyProgress:
    """Progress of a flight: event lines, and on a terminal a `\\r`-updated status line."""

    def __init__(self, vehicle: Vehicle, items: Sequence[ms.MissionItem], stream: TextIO | None = None) -> None:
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


CASES = ("step", "circle")
LANDING_COMMANDS = (ms.MAV_CMD_NAV_LAND, 20)  # NAV_LAND, NAV_RETURN_TO_LAUNCH
LANDED_ON_GROUND = 1  # MAV_LANDED_STATE_ON_GROUND
TEMPORARILY_REJECTED = 1  # MAV_RESULT_TEMPORARILY_REJECTED
ARMABLE_TIMEOUT_S = 30.0  # a vehicle still starting up (no state yet) is not armable: wait for it
ARM_TRIES = 4  # an arm refused for a transient reason is tried again, this many tries in all ...
ARM_RETRY_WINDOW_S = 30.0  # ... within this long after the first
ARMING_DENIED = "Arming denied: "  # the autopilot's refusal, then its pre-arm failures joined by ", "
TRANSIENT_PREARM_FAILURES = frozenset(("no fresh state", "state invalid"))  # Commander.prearm_failures that
# pass by themselves once the autopilot's loop has caught up (a first-run compile pause, a busy machine)
BUILDER_OPTIONS = ("north", "east", "hold_s", "radius", "period", "turns", "centre_north", "centre_east",
                   "altitude", "yaw_deg")


def _paper_mission(args: argparse.Namespace, vehicle: Vehicle) -> list[ms.MissionItem]:
    """The step or circle mission in the global frame, placed about the vehicle's home."""
    home = _vehicle_home(vehicle)
    if home is None:
        raise Failed("the vehicle sent no HOME_POSITION, which --frame global needs")
    return _build(args.mission, args, home)


def cmd_fly(args: argparse.Namespace) -> int:
    # Bad options or a bad file fail before the vehicle is touched.
    if args.mission in CASES:
        items = _build(args.mission, args, DEFAULT_HOME)
    else:
        given = [n for n in BUILDER_OPTIONS if getattr(args, n) is not None]
        if given:
            raise CliError(f"--{given[0].replace('_', '-')} applies to the step and circle missions, not to a file")
        items = _read_file(args.mission, args).items
        if not items:
            raise CliError(f"{args.mission}: no mission items to fly")
    deadline = time.monotonic() + args.timeout
    session = bridge = None
    if args.bridge:
        session = _zenoh_session(args)
        bridge = TelemetryBridge(session, endpoint=_connect_string(args), sysid=args.sysid, log=_log)
    vehicle = None
    armed_by_us = False
    try:
        vehicle = _open_vehicle(args, on_message=bridge.handle if bridge else None)
        if bridge is not None:
            vehicle.listeners.append(lambda _m: bridge.tick())
        if vehicle.state.armed:
            raise Failed("the vehicle is armed already: land and disarm it before flying a new mission")
        if args.mission in CASES and args.frame == "global":
            items = _paper_mission(args, vehicle)
        progress = FlyProgress(vehicle, items)
        vehicle.listeners.append(progress.tick)
        _print_items(items, sys.stderr)
        _upload(vehicle, items)
        try:
            vehicle.wait_armable(min(ARMABLE_TIMEOUT_S, max(0.1, deadline - time.monotonic())))
        except VehicleTimeout as exc:  # the vehicle decides, and its refusal says why
            _log(f"{exc}: arming anyway, for the vehicle's own answer")
        arm_retrying(vehicle, deadline)
        armed_by_us = True
        vehicle.wait_armed(True, 5.0)
        vehicle.start_mission()
        _log("mission started")
        try:
            vehicle.follow_mission(len(items), max(0.0, deadline - time.monotonic()), progress.event)
            progress.event(ProgressEvent("complete", "mission complete; waiting for the landing"))
            if items[-1].command not in LANDING_COMMANDS and vehicle.state.landed_state != LANDED_ON_GROUND:
                vehicle.land()  # a mission that ends in the air: bring the vehicle down
                progress.event(ProgressEvent("land", "commanded NAV_LAND (the mission ends in the air)"))
            vehicle.wait_landed(max(1.0, deadline - time.monotonic()))
            if vehicle.state.armed:
                vehicle.disarm()
                vehicle.wait_armed(False, 5.0)
        finally:
            progress.close()
        armed_by_us = False
        _log("landed and disarmed")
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
    if exc.result == TEMPORARILY_REJECTED:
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
            _log(f"arming refused ({exc.reason or exc.result_name}): try {attempt + 1}/{ARM_TRIES} once armable")
            try:
                vehicle.wait_armable(left, fresh=True)
            except VehicleTimeout:
                raise exc from None


def _land_after_failure(vehicle: Vehicle) -> None:
    """Best effort when the flight script gives up: disarm a vehicle still on the ground, ask
    one in the air to land."""
    try:
        if vehicle.state.landed_state == LANDED_ON_GROUND:
            vehicle.disarm()
            _log("disarmed (still on the ground)")
        else:
            vehicle.land()
            _log("commanded NAV_LAND")
    except VehicleError as exc:
        _log(f"could not bring the vehicle down: {exc}")


def _with_vehicle(args: argparse.Namespace, action: Callable[[Vehicle], int]) -> int:
    """Run a verb on the vehicle (no HEARTBEAT of ours: see the module docstring); VehicleError -> Failed."""
    vehicle = _open_vehicle(args, heartbeat=False)
    try:
        return action(vehicle)
    except VehicleError as exc:
        raise Failed(str(exc)) from None
    finally:
        vehicle.close()


def _acked(action: Callable[[Vehicle], None], done: str) -> Callable[[argparse.Namespace], int]:
    """A verb that is one command: run it, print `done` once it is ACCEPTED."""
    def verb(args: argparse.Namespace) -> int:
        def run(vehicle: Vehicle) -> int:
            action(vehicle)
            print(done)
            return 0
        return _with_vehicle(args, run)
    return verb


def cmd_disarm(args: argparse.Namespace) -> int:
    def run(vehicle: Vehicle) -> int:
        vehicle.disarm(force=args.force)
        print("disarmed" + (" (forced)" if args.force else ""))
        return 0
    return _with_vehicle(args, run)


def cmd_takeoff(args: argparse.Namespace) -> int:
    def run(vehicle: Vehicle) -> int:
        vehicle.takeoff(math.nan if args.altitude is None else args.altitude)
        print("taking off to " + ("MIS_TKO_ALT" if args.altitude is None else f"{args.altitude:g} m above home"))
        return 0
    return _with_vehicle(args, run)


def cmd_mode(args: argparse.Namespace) -> int:
    def run(vehicle: Vehicle) -> int:
        vehicle.set_mode(*PX4_MODES[args.mode])
        print(f"mode {args.mode}")
        return 0
    return _with_vehicle(args, run)


def _param_line(p: Param) -> str:
    return f"{p.name} {pf.value_text(p.value, p.type)}"


def _param_get(args: argparse.Namespace, vehicle: Vehicle) -> int:
    print(_param_line(vehicle.param(args.name)))
    return 0


def _param_set(args: argparse.Namespace, vehicle: Vehicle) -> int:
    old = vehicle.param(args.name)  # its type, and a clear error for a name the vehicle does not have
    problem = pf.check_value(args.value, old.type)
    if problem is not None:
        raise CliError(f"{args.name}: {problem}")
    new = vehicle.set_param(args.name, args.value, old.type)
    print(f"{args.name} {pf.value_text(old.value, old.type)} -> {pf.value_text(new.value, new.type)}")
    return 0


def _param_list(args: argparse.Namespace, vehicle: Vehicle) -> int:
    params = vehicle.params()
    for p in sorted(params, key=lambda p: p.name):
        print(_param_line(p))
    _log(f"{len(params)} parameters")
    return 0


def _param_save(args: argparse.Namespace, vehicle: Vehicle) -> int:
    params = vehicle.params()
    rows = [(p.name, p.value, p.type) for p in params]
    try:
        path = pf.write_params(args.file, rows, args.format, system_id=vehicle.target_system or 1,
                               component_id=AUTOPILOT_COMPONENT_ID)
    except OSError as exc:
        raise CliError(f"cannot write {args.file}: {exc.strerror}") from None
    print(f"wrote {len(rows)} parameters to {path} ({args.format})")
    return 0


def _check_against_vehicle(path: str, entries: Sequence[pf.ParamEntry], have: dict[str, Param],
                           system_id: int) -> None:
    """CliError for the first line that does not fit the vehicle (no such parameter, another type or
    component); a file saved from another system id is only noted, as QGroundControl does."""
    for e in entries:
        where = f"{path}:{e.line}: {e.name}"
        if e.name not in have:
            raise CliError(f"{where}: the vehicle has no such parameter (nothing was set)")
        if e.component_id is not None and e.component_id != AUTOPILOT_COMPONENT_ID:
            raise CliError(f"{where}: component {e.component_id}, but these are the autopilot's parameters "
                           f"(component {AUTOPILOT_COMPONENT_ID}) (nothing was set)")
        if e.type is not None and e.type != have[e.name].type:
            raise CliError(f"{where}: type {e.type} in the file, {have[e.name].type} on the vehicle "
                           f"(nothing was set)")
        problem = pf.check_value(e.value, have[e.name].type)
        if problem is not None:
            raise CliError(f"{where}: {problem} (nothing was set)")
    others = sorted({e.system_id for e in entries if e.system_id is not None and e.system_id != system_id})
    if others:
        _log(f"{path}: saved from system id {', '.join(map(str, others))}; loading into vehicle {system_id}")


def _param_load(args: argparse.Namespace, vehicle: Vehicle, loaded: pf.ParamFile) -> int:
    have = {p.name: p for p in vehicle.params()}
    _check_against_vehicle(args.file, loaded.entries, have, vehicle.target_system or 0)
    pending = [e for e in loaded.entries if pf.float32(e.value) != have[e.name].value]
    unchanged = len(loaded.entries) - len(pending)
    refused: dict[str, ParamRefused] = {}
    while pending:  # a value refused while another still blocks it (γ above GMAX) gets another pass
        left = []
        for e in pending:
            try:
                new = vehicle.set_param(e.name, e.value, have[e.name].type)
            except ParamRefused as exc:
                refused[e.name] = exc
                left.append(e)
                continue
            refused.pop(e.name, None)
            print(f"{e.name} {pf.value_text(have[e.name].value, new.type)} -> {pf.value_text(new.value, new.type)}")
        if len(left) == len(pending):
            break
        pending = left
    changed = len(loaded.entries) - unchanged - len(refused)
    summary = (f"{args.file} ({loaded.format}): {len(loaded.entries)} parameters, {changed} changed, "
               f"{unchanged} already so")
    if refused:
        raise Failed(f"{summary}, {len(refused)} refused: " + "; ".join(str(exc) for exc in refused.values()))
    print(summary)
    return 0


PARAM_ACTIONS: dict[str, Callable[[argparse.Namespace, Vehicle], int]] = {
    "get": _param_get, "set": _param_set, "list": _param_list, "save": _param_save,
}


def cmd_param(args: argparse.Namespace) -> int:
    if args.param_command == "load":  # a malformed file fails before the vehicle is touched
        try:
            loaded = pf.read_params(args.file)
        except pf.ParamFileError as exc:
            raise CliError(f"{exc} (nothing was set)") from None
        return _with_vehicle(args, lambda vehicle: _param_load(args, vehicle, loaded))
    if args.param_command in ("get", "set"):
        problem = pf.check_name(args.name)
        if problem is not None:
            raise CliError(problem)
    return _with_vehicle(args, lambda vehicle: PARAM_ACTIONS[args.param_command](args, vehicle))


def _stop_on_sigterm(stop: threading.Event) -> None:
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, lambda *_: stop.set())


def cmd_bridge(args: argparse.Namespace) -> int:
    connect = _connect_string(args)
    session = _zenoh_session(args)
    try:
        conn = open_mavlink(connect, args.source_sysid)
    except LinkError as exc:
        session.close()
        raise Failed(str(exc)) from None
    rate = args.stream_rate
    on_vehicle = None if rate is None else (lambda sysid: request_streams(conn, sysid, rate))
    bridge = TelemetryBridge(session, endpoint=connect, sysid=args.sysid, link_timeout_s=args.link_timeout,
                             on_vehicle=on_vehicle, log=_log)
    stop = threading.Event()
    _stop_on_sigterm(stop)
    _log(f"bridging {connect} -> zenoh {schema.KEY_ROOT}/<sysid>/... ({args.zenoh_mode})")
    try:
        run_bridge(conn, bridge, stop, args.duration)
    except KeyboardInterrupt:
        pass
    finally:
        bridge.close()
        conn.close()
        session.close()
    _log(f"published {bridge.published} samples; {bridge.handler_errors} messages dropped by a handler error")
    return 0


def tracking(status: dict[str, Any]) -> bool:
    """Is the vehicle tracking its reference (armed and off the ground)? On the ground the reference
    is ground idle, below the vehicle on purpose, and its distance is no error."""
    return bool(status.get("armed")) and status.get("landed_state") in schema.IN_AIR_LANDED_STATES


class WatchConsole:
    """Latest telemetry per vehicle and the rate of each topic, rendered as one line per vehicle."""

    RATE_TOPICS = (("position", "pos"), ("attitude", "att"), ("reference", "ref"), ("actuators", "act"),
                   ("controller", "ctl"))

    def __init__(self) -> None:
        self.latest: dict[int, dict[str, dict[str, Any]]] = {}
        self.counts: dict[int, dict[str, int]] = {}
        self.rates: dict[int, dict[str, float]] = {}
        self.lock = threading.Lock()
        self.last_rates = time.monotonic()

    def add(self, sample: Any) -> None:
        try:
            p = schema.decode(sample.payload.to_bytes())
        except ValueError:
            return
        with self.lock:
            sysid = p["sysid"]
            self.latest.setdefault(sysid, {})[p["topic"]] = p
            c = self.counts.setdefault(sysid, {})
            c[p["topic"]] = c.get(p["topic"], 0) + 1

    def update_rates(self) -> None:
        now = time.monotonic()
        with self.lock:
            span = max(now - self.last_rates, 1e-6)
            self.rates = {sid: {k: n / span for k, n in c.items()} for sid, c in self.counts.items()}
            self.counts = {sid: {} for sid in self.counts}
            self.last_rates = now

    def lines(self) -> list[str]:
        with self.lock:
            latest = {sid: dict(t) for sid, t in self.latest.items()}
            rates = dict(self.rates)
        out = []
        for sid in sorted(latest):
            t = latest[sid]
            st, pos, ref = t.get("status", {}), t.get("position"), t.get("reference")
            parts = [f"{schema.KEY_ROOT}/{sid}", f"{st.get('mode') or '?':<13}",
                     "armed   " if st.get("armed") else "disarmed", f"{st.get('landed', '?'):<9}"]
            m = st.get("mission") or {}
            if m.get("total"):
                parts.append(f"item {(m.get('seq') or 0) + 1}/{m['total']} {m.get('state', '')}")
            if pos:
                parts.append(f"N {pos['x']:7.3f} E {pos['y']:7.3f} alt {-pos['z']:6.3f} m")
                if tracking(st) and ref and None not in (ref.get("x"), ref.get("y"), ref.get("z")):
                    err = math.dist((pos["x"], pos["y"], pos["z"]), (ref["x"], ref["y"], ref["z"]))
                    parts.append(f"|e| {err * 1000:8.2f} mm")
            link = st.get("link") or {}
            if link:
                parts.append("link ok" if link.get("connected") else "LINK LOST")
            r = rates.get(sid, {})
            parts.append(" ".join(f"{short} {r.get(topic, 0.0):4.0f}" for topic, short in self.RATE_TOPICS) + " Hz")
            out.append("  ".join(parts))
        return out or ["(no vehicle yet)"]


def _query_status(session: Any, sysid: int | None, timeout: float) -> list[dict[str, Any]]:
    """Every vehicle's latest status, answered by the bridges' queryables."""
    found = []
    for reply in session.get(schema.status_key("*" if sysid is None else sysid), timeout=timeout):
        if reply.ok is not None:
            try:
                found.append(schema.decode(reply.ok.payload.to_bytes()))
            except ValueError:
                continue
    return found


def cmd_watch(args: argparse.Namespace) -> int:
    session = _zenoh_session(args)
    try:
        if args.once:
            found = _query_status(session, args.sysid, args.timeout)
            for p in found:
                print(json.dumps(p))
            if not found:
                _log(f"no vehicle answered within {args.timeout:g} s")
                return 1
            return 0
        console = WatchConsole()
        key = f"{schema.KEY_ROOT}/{'*' if args.sysid is None else args.sysid}/**"
        sub = session.declare_subscriber(key, console.add)
        for p in _query_status(session, args.sysid, 1.0):
            console.latest.setdefault(p["sysid"], {})["status"] = p
        tty = sys.stdout.isatty()
        shown = 0
        end = math.inf if args.duration is None else time.monotonic() + args.duration
        try:
            while time.monotonic() < end:
                time.sleep(min(args.interval, max(0.0, end - time.monotonic())))
                console.update_rates()
                lines = console.lines()
                if tty and shown:
                    sys.stdout.write(f"\x1b[{shown}F")
                sys.stdout.write("".join(("\x1b[2K" if tty else "") + line + "\n" for line in lines))
                sys.stdout.flush()
                shown = len(lines)
        except KeyboardInterrupt:
            pass
        sub.undeclare()
        return 0
    finally:
        session.close()


def cmd_record(args: argparse.Namespace) -> int:
    from gcs_tools.runs.figures import make_figures
    from gcs_tools.runs.metrics import compute_metrics, describe_phases, write_metrics
    from octo_core.timeseries import read_csv, write_csv
    try:
        airframe = load_airframe(args.airframe)
    except AirframeError as exc:
        raise CliError(f"bad airframe: {exc}") from None
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CliError(f"cannot create {out}: {exc.strerror}") from None
    recorder = Recorder(args.sysid, time_origin=args.time_origin, duration_s=args.duration,
                        until_landed=args.until_landed)
    session = _zenoh_session(args)
    stop = recorder.done
    _stop_on_sigterm(stop)
    key = f"{schema.KEY_ROOT}/{'*' if args.sysid is None else args.sysid}/**"
    tlog = TlogWriter(out / TLOG_NAME, recorder)
    subs = [session.declare_subscriber(key, recorder.subscriber_callback(_log)),
            session.declare_subscriber(schema.raw_key("*" if args.sysid is None else args.sysid),
                                       tlog.subscriber_callback())]
    _log(f"recording {key} -> {out}")
    end = math.inf if args.timeout is None else time.monotonic() + args.timeout
    try:
        while not stop.wait(min(0.2, max(0.0, end - time.monotonic()))):
            if time.monotonic() >= end:
                _log(f"--timeout {args.timeout:g} s reached")
                break
    except KeyboardInterrupt:
        _log("interrupted: writing what was recorded")
    finally:
        time.sleep(RECORD_LINGER_S)  # samples already on their way complete the last rows
        for sub in subs:
            sub.undeclare()
        session.close()
        tlog_path = tlog.close()
    try:
        columns = recorder.columns()
    except ValueError as exc:
        hint = "" if recorder.stats.samples else (f" on {key} (is a bridge publishing there: octo-sim up or "
                                                  "octo-gcs bridge; --zenoh-connect and --sysid right?)")
        raise Failed(f"{exc}{hint}") from None
    case = guess_case(columns) if args.case == "auto" else args.case
    csv_path = write_csv(out / "timeseries.csv", columns)
    try:
        metrics = compute_metrics(read_csv(csv_path), case=case, profile=args.profile,
                                  wall_seconds=recorder.wall_seconds, thrust_min_N=airframe.thrust_min_N,
                                  thrust_max_N=airframe.thrust_max_N)
    except ValueError as exc:  # e.g. a vehicle that never left the ground: the data are kept, no metrics
        kept = ", ".join(str(p) for p in (csv_path, tlog_path) if p is not None)
        raise Failed(f"no metrics: {exc} (wrote {kept})") from None
    st = recorder.stats
    metrics["config"] = {"source": "zenoh", "sysid": recorder.sysid, "time_origin": args.time_origin,
                         "origin_sim_s": None if recorder.origin_ms is None else recorder.origin_ms / 1000.0,
                         "rows": st.rows, "incomplete_rows": st.incomplete_rows, "rejected": st.rejected,
                         "samples": st.samples}
    metrics["airframe"] = {"name": airframe.name, "source": airframe.source}
    artefacts: list[Path | str] = [csv_path, write_metrics(out / "metrics.json", metrics)]
    if tlog_path is not None:
        artefacts.append(f"{tlog_path} ({tlog.messages} MAVLink messages)")
    if args.figures:
        artefacts += make_figures(csv_path, case, out, thrust_max_N=airframe.thrust_max_N, airframe=airframe)
    rms = metrics["rms_position_error_m"]
    print(f"{st.rows} rows ({st.incomplete_rows} incomplete left out), case {case}, RMS position error from "
          f"{metrics['settle_window_start_s']:g} s into the mission: {'n/a' if rms is None else f'{rms:.3e} m'}, "
          f"max |yaw error| {metrics['max_yaw_error_rad']:.3e} rad")
    print(describe_phases(metrics))
    print("wrote " + ", ".join(str(p) for p in artefacts))
    return 0


def cmd_plot(args: argparse.Namespace) -> int:
    from gcs_tools.runs.figures import make_figures
    from octo_core.timeseries import TimeseriesError
    d = Path(args.dir)
    csv_path = d / "timeseries.csv"
    if not csv_path.is_file():
        raise CliError(f"{csv_path}: no such file")
    case, thrust_max = args.case, None
    metrics_path = d / "metrics.json"
    if metrics_path.is_file():
        try:
            metrics = json.loads(metrics_path.read_text())
        except json.JSONDecodeError as exc:
            raise CliError(f"{metrics_path}:{exc.lineno}: not valid JSON: {exc.msg}") from None
        case = case or metrics.get("case")
        thrust_max = metrics.get("thrust_limit_max_N")
    if case not in ("step", "circle"):
        raise CliError(f"which figures? {metrics_path} names no case step or circle: give --case")
    try:
        paths = make_figures(csv_path, case, Path(args.out) if args.out else d, thrust_max_N=thrust_max)
    except TimeseriesError as exc:
        raise CliError(str(exc)) from None
    print("wrote " + ", ".join(str(p) for p in paths))
    return 0


COMMANDS: dict[str, Callable[[argparse.Namespace], int]] = {
    "mission": cmd_mission, "upload": cmd_upload, "download": cmd_download, "clear": cmd_clear,
    "fly": cmd_fly, "bridge": cmd_bridge, "watch": cmd_watch, "record": cmd_record, "plot": cmd_plot,
    "arm": _acked(lambda v: arm_retrying(v, time.monotonic() + ARM_RETRY_WINDOW_S), "armed"),
    "disarm": cmd_disarm, "takeoff": cmd_takeoff, "land": _acked(Vehicle.land, "landing"),
    "rtl": _acked(Vehicle.return_to_launch, "returning to launch"),
    "hold": _acked(lambda v: v.set_mode(*PX4_MODES[HOLD_MODE]), f"holding ({HOLD_MODE})"),
    "mode": cmd_mode, "param": cmd_param,
}


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of octo-gcs; returns the process exit code."""
    args = build_parser().parse_args(argv)
    try:
        return COMMANDS[args.command](args)
    except CliError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    except Failed as exc:
        print(f"{PROG}: failed: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"\n{PROG}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
