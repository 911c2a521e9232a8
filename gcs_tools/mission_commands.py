"""octo-gcs mission, upload, download and clear: the paper's missions as files, and the
vehicle's mission over the MAVLink mission protocol (docs/MISSIONS.md)."""
from __future__ import annotations

import argparse

from gcs_tools import mission_files as mf
from gcs_tools.cli_common import build_mission, open_vehicle, print_items, read_mission_file, upload, vehicle_home
from gcs_tools.transfers import VehicleError
from octo_core.cli import CliError, Failed


def cmd_mission(args: argparse.Namespace) -> int:
    items = build_mission(args.case, args, args.home)
    try:
        path = mf.write_wpl(args.out, items, home=args.home, flavour=args.flavour)
    except OSError as exc:
        raise CliError(f"cannot write {args.out}: {exc.strerror}") from None
    print_items(items)
    print(f"wrote {len(items)} items to {path}")
    return 0


def cmd_upload(args: argparse.Namespace) -> int:
    mission = read_mission_file(args.file, args)
    vehicle = open_vehicle(args)
    try:
        upload(vehicle, mission.items)
    except VehicleError as exc:
        raise Failed(str(exc)) from None
    finally:
        vehicle.close()
    print_items(mission.items)
    return 0


def cmd_download(args: argparse.Namespace) -> int:
    vehicle = open_vehicle(args)
    try:
        items = vehicle.download_mission()
        home = vehicle_home(vehicle) if args.out else None
    except VehicleError as exc:
        raise Failed(str(exc)) from None
    finally:
        vehicle.close()
    print_items(items)
    if args.out:
        try:
            mf.write_wpl(args.out, items, home=home, flavour=args.flavour)
        except OSError as exc:
            raise CliError(f"cannot write {args.out}: {exc.strerror}") from None
        print(f"wrote {len(items)} items to {args.out}"
              + ("" if home else " (no home line: the vehicle sent no HOME_POSITION)"))
    return 0


def cmd_clear(args: argparse.Namespace) -> int:
    vehicle = open_vehicle(args)
    try:
        vehicle.clear_mission()
    except VehicleError as exc:
        raise Failed(str(exc)) from None
    finally:
        vehicle.close()
    print("mission cleared")
    return 0
