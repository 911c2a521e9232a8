"""octo-gcs arm, disarm, takeoff, land, rtl, hold, mode and param: one exchange each.

A verb waits for its COMMAND_ACK (param set: the PARAM_VALUE echo) and prints the result. It
sends no HEARTBEAT: a one-shot command is no ground station staying connected, so its exit
is no lost GCS link to the vehicle's failsafe.
"""
from __future__ import annotations

import argparse
import math
import time
from collections.abc import Callable, Sequence

from gcs_tools import param_files as pf
from gcs_tools import telemetry_schema as schema
from gcs_tools.cli_common import log, open_vehicle
from gcs_tools.fly_command import ARM_RETRY_WINDOW_S, arm_retrying
from gcs_tools.param_transfers import Param, ParamRefused
from gcs_tools.transfers import AUTOPILOT_COMPONENT_ID, VehicleError
from gcs_tools.vehicle import Vehicle
from octo_core.cli import CliError, Failed

# PX4's mode names, as HEARTBEAT.custom_mode decodes (main << 16 | sub << 24): name -> (main, sub)
PX4_MODES = {**{name: (main, 0) for main, name in schema.PX4_MAIN_MODES.items() if main != schema.PX4_MAIN_AUTO},
             **{f"AUTO.{name}": (schema.PX4_MAIN_AUTO, sub) for sub, name in schema.PX4_AUTO_SUB_MODES.items()}}
HOLD_MODE = "AUTO.LOITER"  # MAVSDK's Hold


def with_vehicle(args: argparse.Namespace, action: Callable[[Vehicle], int]) -> int:
    """Run a verb on the vehicle (no HEARTBEAT of ours, see above); VehicleError -> Failed."""
    vehicle = open_vehicle(args, heartbeat=False)
    try:
        return action(vehicle)
    except VehicleError as exc:
        raise Failed(str(exc)) from None
    finally:
        vehicle.close()


def acked(action: Callable[[Vehicle], None], done: str) -> Callable[[argparse.Namespace], int]:
    """A verb that is one command: run it, print `done` once it is ACCEPTED."""
    def verb(args: argparse.Namespace) -> int:
        def run(vehicle: Vehicle) -> int:
            action(vehicle)
            print(done)
            return 0
        return with_vehicle(args, run)
    return verb


cmd_arm = acked(lambda v: arm_retrying(v, time.monotonic() + ARM_RETRY_WINDOW_S), "armed")
cmd_land = acked(Vehicle.land, "landing")
cmd_rtl = acked(Vehicle.return_to_launch, "returning to launch")
cmd_hold = acked(lambda v: v.set_mode(*PX4_MODES[HOLD_MODE]), f"holding ({HOLD_MODE})")


def cmd_disarm(args: argparse.Namespace) -> int:
    def run(vehicle: Vehicle) -> int:
        vehicle.disarm(force=args.force)
        print("disarmed" + (" (forced)" if args.force else ""))
        return 0
    return with_vehicle(args, run)


def cmd_takeoff(args: argparse.Namespace) -> int:
    def run(vehicle: Vehicle) -> int:
        vehicle.takeoff(math.nan if args.altitude is None else args.altitude)
        print("taking off to " + ("MIS_TKO_ALT" if args.altitude is None else f"{args.altitude:g} m above home"))
        return 0
    return with_vehicle(args, run)


def cmd_mode(args: argparse.Namespace) -> int:
    def run(vehicle: Vehicle) -> int:
        vehicle.set_mode(*PX4_MODES[args.mode])
        print(f"mode {args.mode}")
        return 0
    return with_vehicle(args, run)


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
    log(f"{len(params)} parameters")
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
        log(f"{path}: saved from system id {', '.join(map(str, others))}; loading into vehicle {system_id}")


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
        return with_vehicle(args, lambda vehicle: _param_load(args, vehicle, loaded))
    if args.param_command in ("get", "set"):
        problem = pf.check_name(args.name)
        if problem is not None:
            raise CliError(problem)
    return with_vehicle(args, lambda vehicle: PARAM_ACTIONS[args.param_command](args, vehicle))
