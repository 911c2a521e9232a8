"""Parameter files (QGroundControl, MAVProxy) and the parameter protocol's state machines, without sockets."""
from __future__ import annotations

import pytest
from pymavlink import mavparm
from pymavlink.dialects.v20 import common as mavlink

from gcs_tools import param_files as pf
from gcs_tools import param_transfers as pt
from gcs_tools import transfers as tr

REAL32, INT32 = mavlink.MAV_PARAM_TYPE_REAL32, mavlink.MAV_PARAM_TYPE_INT32
PARAMS = [("MIS_SPEED", pf.float32(1.5), REAL32), ("ABS_EPS", pf.float32(0.02), REAL32),
          ("ABS_LMA_LAM", pf.float32(1e-7), REAL32), ("TINY", pf.float32(3e-30), REAL32),
          ("SYS_AUTOSTART", 4001.0, INT32), ("NEG", -3.0, INT32)]
QGC_FILE = """# Onboard parameters for Vehicle 1
#
# Stack: PX4 Pro
# Vehicle: Multi-Rotor
# Version: 1.14.0 dev
# Git Revision: 0123456789abcdef
#
# Vehicle-Id Component-Id Name Value Type
1\t1\tACRO_EXPO\t0.300000011920928955\t9
1\t1\tMOT_1_DIRECTION\t-1\t2
1\t1\tSYS_AUTOSTART\t4001\t6
"""
MAVPROXY_FILE = """MIS_SPEED        1.500000
ABS_EPS          0.020000
# a comment line
SR1_HZ           50.000000   # a comment after the value
PX4_STYLE,0x10
"""


# --- files ------------------------------------------------------------------------------------

def test_a_qgc_file_as_qgroundcontrol_writes_it_is_read_with_ids_and_types() -> None:
    f = pf.parse_params(QGC_FILE)
    assert f.format == "qgc"
    assert [(e.name, e.value, e.type, e.system_id, e.component_id, e.line) for e in f.entries] == [
        ("ACRO_EXPO", 0.300000011920928955, 9, 1, 1, 9), ("MOT_1_DIRECTION", -1.0, 2, 1, 1, 10),
        ("SYS_AUTOSTART", 4001.0, 6, 1, 1, 11)]


def test_a_mavproxy_file_is_read_with_its_comments_commas_and_hex() -> None:
    f = pf.parse_params(MAVPROXY_FILE)
    assert f.format == "mavproxy"
    assert [(e.name, e.value, e.type, e.line) for e in f.entries] == [
        ("MIS_SPEED", 1.5, None, 1), ("ABS_EPS", 0.02, None, 2), ("SR1_HZ", 50.0, None, 4),
        ("PX4_STYLE", 16.0, None, 5)]


@pytest.mark.parametrize("fmt", pf.FORMATS)
def test_written_files_read_back_exactly(tmp_path, fmt: str) -> None:
    path = pf.write_params(tmp_path / f"p.{fmt}", PARAMS, fmt, system_id=3)
    back = pf.read_params(path)
    assert back.format == fmt
    assert sorted((e.name, pf.float32(e.value)) for e in back.entries) == sorted((n, v) for n, v, _ in PARAMS)
    if fmt == "qgc":
        assert {(e.type, e.system_id, e.component_id) for e in back.entries if e.name == "NEG"} == {(INT32, 3, 1)}


def test_the_qgc_layout_is_qgroundcontrols() -> None:
    text = pf.format_qgc(PARAMS, 1, 1)
    lines = text.splitlines()
    assert lines[0] == "# Onboard parameters for Vehicle 1" and lines[5] == "# Vehicle-Id Component-Id Name Value Type"
    assert "1\t1\tABS_EPS\t0.019999999552965164\t9" in lines  # 18 decimals, as QGC writes floats
    assert "1\t1\tSYS_AUTOSTART\t4001\t6" in lines  # integers as integers
    assert "1\t1\tTINY\t3e-30\t9" in lines  # 18 decimals would write 0
    assert [ln.split("\t")[2] for ln in lines[6:]] == sorted(n for n, _, _ in PARAMS)


def test_the_mavproxy_layout_is_mavproxys_and_pymavlink_reads_it(tmp_path) -> None:
    text = pf.format_mavproxy(PARAMS)
    assert "MIS_SPEED        1.500000\n" in text and "ABS_EPS          0.020000\n" in text  # `%-16.16s %f`
    assert "ABS_LMA_LAM      1e-07\n" in text  # %f would write 0.000000: the digits it needs instead
    path = tmp_path / "p.parm"
    path.write_text(text)
    theirs = mavparm.MAVParmDict()
    theirs.load(str(path))
    assert {k: pf.float32(v) for k, v in theirs.items()} == {n: pf.float32(v) for n, v, _ in PARAMS}


def test_a_file_mavproxy_saved_is_read(tmp_path) -> None:
    theirs = mavparm.MAVParmDict()
    theirs.update({"MIS_SPEED": 1.5, "ABS_EPS": 0.02})
    theirs.save(str(tmp_path / "saved.parm"))
    f = pf.read_params(tmp_path / "saved.parm")
    assert f.format == "mavproxy" and {e.name: e.value for e in f.entries} == {"ABS_EPS": 0.02, "MIS_SPEED": 1.5}


MALFORMED = [
    ("QGC", "1\t1\tA\t1\t9\n1\t1\tB\t2\n", ":2: 4 fields, but this is a qgc file"),
    ("QGC", "1\t1\tA\t1\t9\nB 2\n", ":2: 2 fields, but this is a qgc file"),
    ("QGC", "x\t1\tA\t1\t9\n", ":1: vehicle and component ids must be integers"),
    ("QGC", "1\t1\tA\t1\treal\n", ":1: type must be a MAV_PARAM_TYPE number, got 'real'"),
    ("QGC", "1\t1\tA\t1\t42\n", ":1: type 42 is not a MAV_PARAM_TYPE"),
    ("QGC", "1\t1\tA\tone\t9\n", ":1: A: value 'one' is not a number"),
    ("QGC", "1\t1\tA\t1.5\t6\n", ":1: A: 1.5 is not an integer, as type 6 (INT32) needs"),
    ("QGC", "1\t1\tA\t300\t1\n", ":1: A: 300 is outside 0..255 of type 1 (UINT8)"),
    ("QGC", "1\t1\tA\t1e39\t9\n", ":1: A: 1e+39 is beyond the float32 range"),
    ("QGC", "1\t1\tA\tnan\t9\n", ":1: A: nan is not a finite number"),
    ("QGC", "1\t1\tTHIS_NAME_IS_TOO_LONG\t1\t9\n", ":1: THIS_NAME_IS_TOO_LONG is longer than 16 characters"),
    ("MAVProxy", "A 1\nB 2 3\n", ":2: 3 fields, but this is a mavproxy file"),
    ("MAVProxy", "A 1\nB inf\n", ":2: B: inf is not a finite number"),
    ("MAVProxy", "A 1\nB 0xZZ\n", ":2: B: value '0xZZ' is not a number"),
    ("MAVProxy", "A 1\nA 2\n", ":2: A again (first on line 1)"),
    ("neither", "# only a comment\nA 1 2\n", ":2: 3 fields: neither QGroundControl's 5"),
    ("neither", "# nothing but comments\n\n", ": no parameter lines"),
]


@pytest.mark.parametrize(("kind", "text", "problem"), MALFORMED)
def test_a_malformed_file_names_the_line_and_the_problem(tmp_path, kind: str, text: str, problem: str) -> None:
    path = tmp_path / "bad.params"
    path.write_text(text)
    with pytest.raises(pf.ParamFileError) as err:
        pf.read_params(path)
    assert str(err.value).startswith(str(path)) and problem in str(err.value), kind


def test_an_unreadable_file_is_a_file_error(tmp_path) -> None:
    with pytest.raises(pf.ParamFileError, match="No such file"):
        pf.read_params(tmp_path / "missing.params")
    (tmp_path / "binary.params").write_bytes(b"\xff\xfe\x00")
    with pytest.raises(pf.ParamFileError, match="not a text file"):
        pf.read_params(tmp_path / "binary.params")


def test_value_text_is_the_shortest_that_reads_back() -> None:
    assert pf.value_text(pf.float32(0.02)) == "0.02" and pf.value_text(pf.float32(1.0)) == "1"
    assert pf.value_text(pf.float32(57.29578)) == "57.29578"
    assert pf.value_text(4001.0, INT32) == "4001"
    v = pf.float32(0.1 + 1e-8)
    assert pf.float32(float(pf.value_text(v))) == v


# --- the parameter protocol ---------------------------------------------------------------------

def value(name: str, v: float, index: int, count: int, kind: int = REAL32) -> object:
    return mavlink.MAVLink_param_value_message(name.encode(), v, kind, count, index)


def test_list_takes_every_index_and_asks_for_the_missing_ones_by_index() -> None:
    t = pt.ParamList(target_system=1, timeout_s=1.0, retries=1)
    assert [m.get_type() for m in t.start(0.0)] == ["PARAM_REQUEST_LIST"]
    assert [m.get_type() for m in t.poll(1.0)] == ["PARAM_REQUEST_LIST"]  # no answer: ask for the list again
    for i in (0, 2, 4):
        t.handle(value(f"P{i}", float(i), i, 5), 1.1)
    t.handle(value("ECHO", 9.0, 65535, 5), 1.2)  # not an index of the list: ignored
    assert t.missing() == [1, 3] and not t.done
    assert t.poll(2.0) == []  # quiet for less than the timeout since the last new one
    asks = t.poll(2.1)
    assert [(m.get_type(), m.param_index, m.param_id) for m in asks] == [("PARAM_REQUEST_READ", 1, ""),
                                                                          ("PARAM_REQUEST_READ", 3, "")]
    t.handle(value("P1", 1.0, 1, 5), 2.2)
    assert [m.param_index for m in t.poll(3.2)] == [3]
    t.handle(value("P3", 3.0, 3, 5), 3.3)
    assert t.done and [(p.name, p.value, p.index) for p in t.params] == [(f"P{i}", float(i), i) for i in range(5)]


def test_list_gives_up_naming_what_is_missing() -> None:
    t = pt.ParamList(target_system=1, timeout_s=1.0, retries=1)
    t.start(0.0)
    t.handle(value("P0", 0.0, 0, 3), 0.1)
    t.poll(1.1)
    with pytest.raises(tr.VehicleTimeout, match=r"PARAM_VALUE for 2 of 3 parameters \(index 1, \.\.\.\) did not "
                                                r"come after 2 tries"):
        t.poll(2.1)


def test_list_asks_for_at_most_a_batch_of_missing_indices_at_once() -> None:
    t = pt.ParamList(target_system=1, timeout_s=1.0)
    t.start(0.0)
    t.handle(value("P0", 0.0, 0, 100), 0.1)
    assert [m.param_index for m in t.poll(1.1)] == list(range(1, 1 + pt.PARAM_READ_BATCH))


def test_read_by_name_takes_only_that_names_value_and_resends() -> None:
    t = pt.ParamRead("MIS_SPEED", target_system=1, timeout_s=0.5, retries=1)
    (ask,) = t.start(0.0)
    assert (ask.get_type(), ask.param_id, ask.param_index) == ("PARAM_REQUEST_READ", "MIS_SPEED", -1)
    t.handle(value("MIS_SPEED_X", 2.0, 3, 9), 0.1)
    assert not t.done
    assert [m.param_id for m in t.poll(0.5)] == ["MIS_SPEED"]
    with pytest.raises(tr.VehicleTimeout, match="PARAM_VALUE MIS_SPEED \\(does the vehicle have such a parameter"):
        t.poll(1.0)
    t = pt.ParamRead("MIS_SPEED", target_system=1)
    t.start(0.0)
    t.handle(value("MIS_SPEED", 1.5, 3, 9), 0.1)
    assert t.done and t.param == pt.Param("MIS_SPEED", 1.5, REAL32, 3, 9)


def test_a_16_character_name_without_its_nul_is_read() -> None:
    assert pt.param_name(b"ABCDEFGHIJKLMNOP") == "ABCDEFGHIJKLMNOP"
    assert pt.param_name("MIS_SPEED\x00\x00") == "MIS_SPEED"


def test_set_accepts_the_exact_echo_and_a_different_echo_is_a_refusal() -> None:
    t = pt.ParamSet("ABS_EPS", 0.02, REAL32, target_system=1)
    (msg,) = t.start(0.0)
    assert (msg.get_type(), msg.param_id, msg.param_value, msg.param_type) == ("PARAM_SET", "ABS_EPS",
                                                                              pf.float32(0.02), REAL32)
    assert [m.get_type() for m in t.poll(0.5)] == ["PARAM_SET"]  # the echo was lost: set again
    t.handle(value("ABS_EPS", pf.float32(0.02), 7, 9), 0.6)
    assert t.done and t.param.value == pf.float32(0.02)
    t = pt.ParamSet("ABS_GAM_X", 100.0, REAL32, target_system=1)
    t.start(0.0)
    t.handle(value("ABS_GAM", 100.0, 1, 9), 0.1)  # another parameter's value
    with pytest.raises(pt.ParamRefused, match="ABS_GAM_X 100 refused: the vehicle kept 0.5") as err:
        t.handle(value("ABS_GAM_X", 0.5, 2, 9), 0.2)
    assert (err.value.asked, err.value.kept) == (100.0, 0.5)
