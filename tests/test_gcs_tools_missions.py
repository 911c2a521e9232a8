"""Mission items, the paper missions and mission files (WPL as QGC, MAVProxy, Mission Planner write them; .plan)."""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavwp
from pymavlink.dialects.v20 import common as mavlink

from gcs_tools import gcs_cli
from gcs_tools import mission_files as mf
from gcs_tools import missions as ms
from octo_core.geodesy import DEFAULT_HOME, Home, LocalTangentPlane

MISSION_PLANNER_WPL = (
    "QGC WPL 110\r\n"
    "0\t1\t0\t16\t0\t0\t0\t0\t47.397742\t8.545594\t488.000000\t1\r\n"
    "1\t0\t3\t22\t0.00000000\t0.00000000\t0.00000000\t0.00000000\t0.00000000\t0.00000000\t10.000000\t1\r\n"
    "2\t0\t3\t16\t2.00000000\t0.00000000\t0.00000000\t0.00000000\t47.39784000\t8.54572000\t10.000000\t1\r\n"
    "3\t0\t3\t21\t0.00000000\t0.00000000\t0.00000000\t0.00000000\t47.39784000\t8.54572000\t0.000000\t1\r\n"
)

# A .plan as QGroundControl 4.x saves it for PX4 (firmwareType 12, multirotor vehicleType 2).
QGC_PLAN = {
    "fileType": "Plan",
    "geoFence": {"circles": [], "polygons": [], "version": 2},
    "groundStation": "QGroundControl",
    "mission": {
        "cruiseSpeed": 15, "firmwareType": 12, "globalPlanAltitudeMode": 1, "hoverSpeed": 5,
        "items": [
            {"AMSLAltAboveTerrain": None, "Altitude": 10, "AltitudeMode": 1, "autoContinue": True,
             "command": 22, "doJumpId": 1, "frame": 3,
             "params": [0, 0, 0, None, 47.3977419, 8.5455938, 10], "type": "SimpleItem"},
            {"AMSLAltAboveTerrain": None, "Altitude": 10, "AltitudeMode": 1, "autoContinue": True,
             "command": 16, "doJumpId": 2, "frame": 3,
             "params": [0, 0, 0, None, 47.3978, 8.5457, 10], "type": "SimpleItem"},
            {"autoContinue": True, "command": 178, "doJumpId": 3, "frame": 2,
             "params": [1, 2.5, -1, 0, 0, 0, 0], "type": "SimpleItem"},
            {"AMSLAltAboveTerrain": None, "Altitude": 0, "AltitudeMode": 1, "autoContinue": True,
             "command": 21, "doJumpId": 4, "frame": 3,
             "params": [0, 0, 0, None, 47.3978, 8.5457, 0], "type": "SimpleItem"},
        ],
        "plannedHomePosition": [47.3977419, 8.5455938, 488.1], "vehicleType": 2, "version": 2,
    },
    "rallyPoints": {"points": [], "version": 2},
    "version": 1,
}


def test_circle_mission_is_the_papers_case_2() -> None:
    circle, land = ms.circle_mission()
    assert (circle.command, circle.frame, circle.x, circle.y, circle.z) == (ms.OCTO_CIRCLE, 1, 0, 0, -5.0)
    assert (circle.param1, circle.param2, circle.param3, circle.param4) == (0.25, 10.0, 4.0, 0.0)
    assert (circle.seq, circle.current, land.seq, land.current) == (0, 1, 1, 0)
    # Four whole turns end where the circle starts: north 0, east r; land there, on the ground.
    assert (land.command, land.frame, land.x, land.y, land.z) == (mavlink.MAV_CMD_NAV_LAND, 1, 0, 2500, 0.0)


def test_step_mission_is_the_papers_case_1_and_options_reach_the_items() -> None:
    step, land = ms.step_mission()
    assert (step.command, step.x, step.y, step.z) == (ms.OCTO_STEP, 10000, 10000, -1.0)
    assert step.param1 == 20.0 and step.param4 == pytest.approx(57.29578, abs=1e-5)
    assert (land.x, land.y, land.z, land.param4) == (10000, 10000, 0.0, step.param4)
    step, _ = ms.step_mission(north=-2.5, east=0.125, altitude=3.0, yaw_deg=-90.0, hold_s=5.0)
    assert (step.x_value, step.y_value, step.z, step.param1, step.param4) == (-2.5, 0.125, -3.0, 5.0, -90.0)
    circle, land = ms.circle_mission(radius=1.0, period=8.0, turns=2.25, altitude=3.0, yaw_deg=45.0,
                                     centre_north=2.0, centre_east=-1.0)
    assert (circle.param1, circle.param2, circle.param3, circle.param4) == (1.0, 8.0, 2.25, 45.0)
    assert (circle.x_value, circle.y_value, circle.z) == (2.0, -1.0, -3.0)
    # 2.25 turns end a quarter turn on: north = cx + r, east = cy.
    assert (land.x_value, land.y_value) == (3.0, -1.0)


def test_global_frame_places_the_mission_about_home_to_a_centimetre() -> None:
    home = Home(-35.363261, 149.165230, 584.0)
    step, land = ms.step_mission(frame="global", home=home)
    assert step.frame == mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT and step.z == 1.0 and land.z == 0.0
    ned = LocalTangentPlane(home).geodetic_to_ned(step.x_value, step.y_value, home.alt_m)
    assert np.allclose(ned[:2], [1.0, 1.0], atol=0.012)
    circle, _ = ms.circle_mission(frame="global", home=home)
    assert (circle.x, circle.y) == (round(home.lat_deg * 1e7), round(home.lon_deg * 1e7))


@pytest.mark.parametrize("kw", [dict(radius=0.0), dict(period=-1.0), dict(turns=0.0), dict(altitude=0.0),
                                dict(yaw_deg=math.nan), dict(centre_north=math.inf)])
def test_circle_mission_refuses_bad_options(kw: dict) -> None:
    with pytest.raises(ValueError, match=next(iter(kw))):
        ms.circle_mission(**kw)


def test_mission_item_checks_its_fields_and_stores_float32() -> None:
    with pytest.raises(ValueError, match="command"):
        ms.MissionItemInt(70000)
    with pytest.raises(ValueError, match="x must be an integer"):
        ms.MissionItemInt(16, x=2**31)
    with pytest.raises(ValueError, match="param2"):
        ms.MissionItemInt(16, param2=math.inf)
    with pytest.raises(ValueError, match="does not fit"):
        ms.MissionItemInt.from_values(16, 1, x=300000.0)  # 3e5 m x 1e4 > int32
    item = ms.MissionItemInt(16, param1=0.1, param4=math.nan)
    assert item.param1 == float(np.float32(0.1)) and math.isnan(item.param4)
    assert item == ms.MissionItemInt(16, param1=0.1, param4=math.nan)  # NaN compares equal here
    nan_xy = ms.MissionItemInt.from_values(21, 3, x=math.nan, y=math.nan)
    assert (nan_xy.x, nan_xy.y) == (ms.INT32_MAX, ms.INT32_MAX) and math.isnan(nan_xy.x_value)


def _mixed_items() -> list[ms.MissionItemInt]:
    """Both paper missions in both frames, a NaN yaw, a non-location command and a negative local x."""
    items = ms.circle_mission() + ms.step_mission(north=-1.23456) + ms.circle_mission(frame="global")
    items += [ms.MissionItemInt.from_values(21, 3, (0, 0, 0, math.nan), math.nan, math.nan, 0.0),
              ms.MissionItemInt(mavlink.MAV_CMD_DO_CHANGE_SPEED, 2, 1.0, 2.5, -1.0, 0.0)]
    return items


@pytest.mark.parametrize("flavour", mf.FLAVOURS)
def test_wpl_round_trip_is_exact_in_every_flavour(tmp_path: Path, flavour: str) -> None:
    items = ms.numbered(_mixed_items())
    path = mf.write_wpl(tmp_path / "m.waypoints", items, home=DEFAULT_HOME, flavour=flavour)
    back = mf.read_wpl(path, flavour=flavour)
    assert back.items == items
    assert back.home == (None if flavour == "mavproxy" else DEFAULT_HOME)


def test_wpl_text_is_what_ardupilot_tools_write(tmp_path: Path) -> None:
    path = mf.write_wpl(tmp_path / "circle.waypoints", ms.circle_mission())
    assert path.read_text().split("\n") == [
        "QGC WPL 110",
        "0\t1\t0\t16\t0\t0\t0\t0\t47.3977420\t8.5455940\t488\t1",
        "1\t1\t1\t31001\t0.25\t10\t4\t0\t0.0000\t0.0000\t-5\t1",
        "2\t0\t1\t21\t0\t0\t0\t0\t0.0000\t0.2500\t0\t1",
        "",
    ]


def _mavproxy_wire(wp: object) -> tuple[int, int]:
    """MAVProxy 1.8's MISSION_ITEM -> MISSION_ITEM_INT conversion (mission_item_protocol.py)."""
    if mf.has_location(wp.command):
        return int(wp.x * 1.0e7), int(wp.y * 1.0e7)
    return int(wp.x), int(wp.y)


@pytest.mark.parametrize("flavour, to_wire", [
    ("mavproxy", _mavproxy_wire),
    ("qgc", lambda wp: (round(wp.x * 1e7), round(wp.y * 1e7))),  # QGC's PlanManager: param5/6 x 1e7
])
def test_other_tools_send_the_same_wire_values_from_a_flavoured_file(tmp_path: Path, flavour: str, to_wire) -> None:
    items = ms.numbered(_mixed_items())
    path = mf.write_wpl(tmp_path / "m.txt", items, flavour=flavour)
    loader = mavwp.MAVWPLoader()
    loader.load(str(path))  # pymavlink's loader, which MAVProxy's `wp load` uses
    wps = [loader.wp(i) for i in range(loader.count())]
    if flavour == "qgc":
        assert wps[0].x == pytest.approx(DEFAULT_HOME.lat_deg)  # home line, which QGC drops
        wps = wps[1:]
    assert [(wp.command, wp.frame) for wp in wps] == [(it.command, it.frame) for it in items]
    for wp, it in zip(wps, items):
        if it.x != ms.INT32_MAX:
            assert to_wire(wp) == (it.x, it.y), it.describe()


def test_one_global_file_gives_mavproxy_and_qgc_the_same_paper_items(tmp_path: Path) -> None:
    """OCTO_STEP/OCTO_CIRCLE are MAV_CMD_WAYPOINT_USER_1/2, items with a location, so MAVProxy
    scales their x/y as QGroundControl does: one global-frame file serves both (MAVProxy exactly,
    QGroundControl, which rounds the half unit the file adds for MAVProxy's truncation, to 1e-7 deg)."""
    assert ms.OCTO_STEP == mavlink.MAV_CMD_WAYPOINT_USER_1 and ms.OCTO_CIRCLE == mavlink.MAV_CMD_WAYPOINT_USER_2
    assert mf.has_location(ms.OCTO_STEP) and mf.has_location(ms.OCTO_CIRCLE)
    items = ms.numbered(ms.step_mission(frame="global") + ms.circle_mission(frame="global"))
    path = mf.write_wpl(tmp_path / "m.txt", items, flavour="mavproxy")
    loader = mavwp.MAVWPLoader()
    loader.load(str(path))
    wps = [loader.wp(i) for i in range(loader.count())]
    assert [wp.command for wp in wps] == [it.command for it in items]
    assert ms.OCTO_STEP in [it.command for it in items] and ms.OCTO_CIRCLE in [it.command for it in items]
    for wp, it in zip(wps, items):
        assert _mavproxy_wire(wp) == (it.x, it.y), it.describe()
        assert abs(round(wp.x * 1e7) - it.x) <= 1 and abs(round(wp.y * 1e7) - it.y) <= 1, it.describe()


def test_wpl_saved_by_mavproxy_reads_with_home_at_seq_0(tmp_path: Path) -> None:
    """MAVProxy's `wp save` from ArduPilot: its item 0 is home, floats as "%f"."""
    loader = mavwp.MAVWPLoader()
    rows = [(0, 16, 47.397742, 8.545594, 488.0), (3, 22, 0.0, 0.0, 10.0), (3, 16, 47.39784, 8.54572, 10.0),
            (3, 21, 47.39784, 8.54572, 0.0)]
    for seq, (frame, cmd, x, y, z) in enumerate(rows):
        loader.add(mavlink.MAVLink_mission_item_message(1, 1, seq, frame, cmd, int(seq == 0), 1,
                                                        0, 0, 0, 0, x, y, z, 0))
    loader.save(str(tmp_path / "saved.txt"))
    read = mf.read_wpl(tmp_path / "saved.txt", flavour="mavproxy")
    assert read.home == Home(47.397742, 8.545594, 488.0)
    assert [(it.seq, it.frame, it.command) for it in read.items] == [(0, 3, 22), (1, 3, 16), (2, 3, 21)]
    assert (read.items[1].x, read.items[1].y, read.items[1].z) == (473978400, 85457200, 10.0)


def test_wpl_written_by_mission_planner(tmp_path: Path) -> None:
    path = tmp_path / "mp.waypoints"
    path.write_bytes(MISSION_PLANNER_WPL.encode())
    read = mf.read_mission(path)
    assert read.home == Home(47.397742, 8.545594, 488.0)
    assert [(it.command, it.frame, it.x, it.y, it.z) for it in read.items] == [
        (22, 3, 0, 0, 10.0), (16, 3, 473978400, 85457200, 10.0), (21, 3, 473978400, 85457200, 0.0)]
    assert read.items[1].param1 == 2.0
    assert mf.read_wpl(path, home_item="no").items[0].command == 16  # home kept as an item when asked


def test_wpl_without_home_line_keeps_its_first_item(tmp_path: Path) -> None:
    path = mf.write_wpl(tmp_path / "m.txt", ms.step_mission(), flavour="mavproxy")
    read = mf.read_wpl(path, flavour="mavproxy")
    assert read.home is None and read.items[0].command == ms.OCTO_STEP


def test_qgc_plan_as_qgroundcontrol_writes_it(tmp_path: Path) -> None:
    path = tmp_path / "mission.plan"
    path.write_text(json.dumps(QGC_PLAN, indent=4))
    read = mf.read_mission(path)
    assert read.format == "plan" and read.home == Home(47.3977419, 8.5455938, 488.1)
    takeoff, wp, speed, land = read.items
    assert (takeoff.command, takeoff.frame, takeoff.x, takeoff.y, takeoff.z) == (22, 3, 473977419, 85455938, 10.0)
    assert math.isnan(takeoff.param4)  # null -> NaN: "unset", keep the current yaw
    assert (speed.command, speed.frame, speed.param1, speed.param2, speed.param3) == (178, 2, 1.0, 2.5, -1.0)
    assert (land.command, land.z, [it.seq for it in read.items]) == (21, 0.0, [0, 1, 2, 3])


def _plan_with(tmp_path: Path, edit) -> Path:
    doc = json.loads(json.dumps(QGC_PLAN))
    edit(doc)
    path = tmp_path / "bad.plan"
    path.write_text(json.dumps(doc))
    return path


@pytest.mark.parametrize("edit, message", [
    (lambda d: d["mission"]["items"].insert(1, {"type": "ComplexItem", "complexItemType": "survey", "version": 5}),
     r"mission\.items\[1\]: ComplexItem 'survey' is not supported"),
    (lambda d: d["mission"]["items"][2].pop("params"), r"mission\.items\[2\]: missing key 'params'"),
    (lambda d: d["mission"]["items"][0]["params"].pop(), r"mission\.items\[0\]\.params: expected a list of 7"),
    (lambda d: d["mission"]["items"][3]["params"].__setitem__(1, "x"), r"mission\.items\[3\]\.params\[1\]"),
    (lambda d: d["mission"]["items"][0].__setitem__("frame", 99), r"mission\.items\[0\]\.frame: 99 is not a MAV_FRAME"),
    (lambda d: d.__setitem__("fileType", "GeoFence"), r"fileType: expected 'Plan'"),
    (lambda d: d["mission"].__setitem__("version", 1), r"mission\.version: only version 2"),
    (lambda d: d["mission"].__setitem__("plannedHomePosition", [91, 0, 0]), r"plannedHomePosition: home latitude"),
    # numbers JSON allows but no mission can hold (each gave a traceback)
    (lambda d: d["mission"]["items"][0]["params"].__setitem__(4, math.inf),
     r"items\[0\]\.params\[4\]: expected a finite"),
    (lambda d: d["mission"]["items"][0]["params"].__setitem__(4, 10**400), r"items\[0\]\.params\[4\]: .* out of range"),
    (lambda d: d["mission"]["items"][0].__setitem__("command", 10**400), r"items\[0\]\.command: must be in 0\.\.65535"),
    (lambda d: d["mission"].__setitem__("plannedHomePosition", [math.inf, 8, 488]), r"plannedHomePosition\[0\]"),
])
def test_malformed_plan_files_name_the_item_or_key(tmp_path: Path, edit, message: str) -> None:
    path = _plan_with(tmp_path, edit)
    with pytest.raises(mf.MissionFileError, match=message) as err:
        mf.read_mission(path)
    assert str(path) in str(err.value)


def test_plan_nested_too_deeply_is_a_mission_file_error(tmp_path: Path) -> None:
    path = tmp_path / "deep.plan"
    path.write_text('{"fileType": "Plan", "mission": ' + "[" * 100_000 + "]" * 100_000 + "}")
    with pytest.raises(mf.MissionFileError, match=r"deep\.plan: JSON nested too deeply"):
        mf.read_mission(path)


def test_plan_that_is_not_json_names_the_line(tmp_path: Path) -> None:
    path = tmp_path / "broken.plan"
    path.write_text('{\n  "fileType": "Plan",\n  "mission": {,}\n}\n')
    with pytest.raises(mf.MissionFileError, match=r"broken\.plan:3: not valid JSON"):
        mf.read_mission(path)


GOOD_LINE = "1\t0\t3\t16\t0\t0\t0\t0\t47.39\t8.54\t10\t1"


@pytest.mark.parametrize("text, message", [
    ("QGC WPL 100\n" + GOOD_LINE, r":1: expected the header 'QGC WPL 110'"),
    ("QGC WPL 110\n1\t0\t3\t16\t0\t0\t0\t0\t47.39\t8.54\t10\n", r":2: expected 12 fields .* found 11"),
    ("QGC WPL 110\n" + GOOD_LINE + "\n\n# a comment\n2\t0\t3\t16\t0\tabc\t0\t0\t1\t2\t3\t1\n",
     r":5: param2 is not a number: 'abc'"),
    ("QGC WPL 110\n" + GOOD_LINE + "\n3\t0\t3\t16\t0\t0\t0\t0\t1\t2\t3\t1\n", r":3: seq 3 where 2 was expected"),
    ("QGC WPL 110\n1\t0\t77\t16\t0\t0\t0\t0\t1\t2\t3\t1\n", r":2: frame 77 is not a MAV_FRAME"),
    ("QGC WPL 110\n1\t2\t3\t16\t0\t0\t0\t0\t1\t2\t3\t1\n", r":2: current must be in 0..1"),
    ("QGC WPL 110\n1\t0\t3\t16\t0\t0\t0\t0\t1\tinf\t3\t1\n", r":2: not a finite number"),
    ("QGC WPL 110\n1\t0\t3\t16\t0\t0\t0\t0\t400\t2\t3\t1\n", r":2: 400 is out of range"),
    ("QGC WPL 110\n1\t0\t3\t16\t0\t0\t0\t0\t1e999999999\t2\t3\t1\n", r":2: 1e999999999 is out of range"),
])
def test_malformed_wpl_files_name_the_line(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "bad.txt"
    path.write_text(text)
    with pytest.raises(mf.MissionFileError, match=message) as err:
        mf.read_mission(path)
    assert str(err.value).startswith(str(path))


def test_missing_file_is_a_mission_file_error(tmp_path: Path) -> None:
    with pytest.raises(mf.MissionFileError, match="cannot read"):
        mf.read_mission(tmp_path / "nope.plan")


def test_octo_gcs_mission_writes_the_file_and_refuses_bad_options(tmp_path: Path, capsys) -> None:
    out = tmp_path / "circle.waypoints"
    assert gcs_cli.main(["mission", "circle", "--radius", "0.5", "--turns", "2", "--yaw", "10", "--out", str(out)]) == 0
    circle = mf.read_wpl(out).items[0]
    assert (circle.param1, circle.param3, circle.param4) == (0.5, 2.0, 10.0)
    assert "wrote 2 items" in capsys.readouterr().out
    assert gcs_cli.main(["mission", "step", "--yaw-deg", "30", "--hold", "3", "--frame", "global",
                         "--out", str(out)]) == 0
    step = mf.read_wpl(out).items[0]
    assert (step.frame, step.param1, step.param4) == (3, 3.0, 30.0)
    with pytest.raises(SystemExit):
        gcs_cli.main(["mission", "circle", "--radius", "-1", "--out", str(out)])
    assert "must be a positive number" in capsys.readouterr().err
    assert gcs_cli.main(["mission", "step", "--out", str(tmp_path / "no" / "dir" / "m.txt")]) == 2


@pytest.mark.parametrize("argv", [["mission", "step"], ["mission", "circle"], ["upload"], ["download"], ["clear"],
                                  ["fly"], ["bridge"], ["watch"], ["record"], ["plot"]])
def test_every_subcommand_help_states_defaults(argv: list[str], capsys) -> None:
    with pytest.raises(SystemExit) as exit_:
        gcs_cli.main([*argv, "--help"])
    assert exit_.value.code == 0
    text = capsys.readouterr().out
    assert "default" in text
    options = [line.split()[0] for line in text.splitlines() if line.strip().startswith("--")]
    assert options, text
