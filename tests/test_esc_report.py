"""Rotor failures on the GCS link and on zenoh: ESC_INFO / ESC_STATUS as the MAVLink spec defines
them, their failure flags from the Commander's failed rotors, FAIL_ACT, the zenoh status fields
and the `octo-gcs watch` line (docs/DESIGN.md §11.2)."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from autopilot.gcs.telemetry import (
    ID_ESC_INFO,
    ID_ESC_STATUS,
    ID_NAMED_VALUE_FLOAT,
    STREAMABLE,
    Telemetry,
    control_intervals,
)
from autopilot.vehicle.failure_reaction import SEVERITY
from autopilot.vehicle.rotor_health import STALE_S
from gcs_inprocess import InProcessVehicle
from gcs_tools import telemetry_schema as schema
from gcs_tools import zenoh_commands
from octo_core import failure_report as fr
from octo_core.sim_link_messages import MAVLink_esc_status_message, encode, new_codec, rpm_from_rad_s
from test_gcs_commands import Bench

M = mavlink


def wire(*msgs: M.MAVLink_message) -> list[M.MAVLink_message]:
    """Through the autopilot's codec and back through pymavlink's own decoder."""
    tx = new_codec(1, 1)
    return M.MAVLink(None).parse_buffer(b"".join(encode(tx, m) for m in msgs)) or []


@pytest.fixture(scope="module")
def flying() -> tuple[InProcessVehicle, Telemetry]:
    """An in-process vehicle hovering after takeoff, its telemetry seeing every tick (as the link's poll)."""
    v = InProcessVehicle()
    telemetry = Telemetry(v.commander, v.ltp, 1)
    v.run(0.2)
    assert v.commander.arm() == M.MAV_RESULT_ACCEPTED
    v.commander.takeoff(2.0)
    for _ in range(500):
        v.tick()
        telemetry.observe(v.commander.last)
    return v, telemetry


def test_esc_info_matches_the_spec_definition() -> None:
    # CRC extra as mavgen computes it (message_checksum) from the spec's fields in wire order.
    crc = M.x25crc()
    crc.accumulate("ESC_INFO ")
    for ftype, name, n in (("uint64_t", "time_usec", 0), ("uint32_t", "error_count", 4), ("uint16_t", "counter", 0),
                           ("uint16_t", "failure_flags", 4), ("int16_t", "temperature", 4), ("uint8_t", "index", 0),
                           ("uint8_t", "count", 0), ("uint8_t", "connection_type", 0), ("uint8_t", "info", 0)):
        crc.accumulate(ftype + " ")
        crc.accumulate(name + " ")
        if n:
            crc.accumulate([n])
    assert (crc.crc & 0xFF) ^ (crc.crc >> 8) == fr.MAVLink_esc_info_message.crc_extra == 251
    assert fr.MAVLink_esc_info_message.unpacker.size == 46
    assert M.mavlink_map[fr.MSG_ID_ESC_INFO] is fr.MAVLink_esc_info_message
    sent = fr.MAVLink_esc_info_message(4, 123456789, 77, 8, 1, 0b1011, [0, 64, 32, 0], [1, 2, 3, 2**32 - 1],
                                       [32767, -5, 100, 0])
    rx = new_codec(2, 2)  # the autopilot's own fast decoder, and pymavlink's
    for back in (wire(sent)[0], rx.parse_buffer(encode(new_codec(1, 1), sent))[0]):
        assert back.to_dict() == {**sent.to_dict()}
        assert (back.index, back.counter, back.failure_flags, back.temperature[1]) == (4, 77, [0, 64, 32, 0], -5)


def test_failure_flags_follow_the_spec_meanings() -> None:
    assert fr.failure_flags("stuck") == fr.ESC_FAILURE_MOTOR_STUCK == 32
    for kind in ("off", "slow", "mismatch", "efficiency", "a kind yet to come"):
        assert fr.failure_flags(kind) == fr.ESC_FAILURE_GENERIC == 64
    assert fr.kind_from_flags(32) == "stuck" and fr.kind_from_flags(64) == "failed"
    assert [fr.reaction_name(fr.reaction_code(r)) for r in (None, *fr.FAILURE_REACTIONS)] == [None,
                                                                                             *fr.FAILURE_REACTIONS]
    assert fr.reaction_code("dance") == fr.UNKNOWN_REACTION_CODE and fr.reaction_name(255) == "unknown"


def test_esc_info_carries_the_failed_rotors_and_the_telemetry_freshness(flying) -> None:
    v, telemetry = flying
    c = v.commander
    snap = c.last
    c.failed_rotors = {3: "off", 6: "stuck", 8: "efficiency"}
    try:
        low, high = wire(*telemetry.build(ID_ESC_INFO, snap))
    finally:
        c.failed_rotors = {}
    assert (low.index, high.index) == (0, 4) and low.count == high.count == 8
    assert low.failure_flags == [0, 0, fr.ESC_FAILURE_GENERIC, 0]
    assert high.failure_flags == [0, fr.ESC_FAILURE_MOTOR_STUCK, 0, fr.ESC_FAILURE_GENERIC]
    assert low.info == high.info == 0b1111  # every ESC reported in this tick
    assert low.counter == telemetry.esc_reports == 500  # a new rotor-speed array each tick in-process
    assert low.time_usec == int(round(snap.t * 1e6)) and low.connection_type == fr.ESC_CONNECTION_TYPE_SERIAL
    assert low.temperature == [fr.TEMPERATURE_NOT_SUPPLIED] * 4 and low.error_count == [0] * 4
    [healthy, _] = telemetry.build(ID_ESC_INFO, snap)
    assert healthy.failure_flags == [0] * 4
    # The same report, STALE_S later: the ESCs are offline, the Commander's judgement stays.
    stale = dataclasses.replace(snap, t=snap.t + STALE_S + 0.01)
    c.failed_rotors = {3: "off"}
    try:
        low, high = telemetry.build(ID_ESC_INFO, stale)
    finally:
        c.failed_rotors = {}
    assert low.info == high.info == 0 and low.failure_flags[2] == fr.ESC_FAILURE_GENERIC
    assert telemetry.esc_reports == 500


def test_esc_status_reports_the_rotor_speeds_in_rpm(flying) -> None:
    v, telemetry = flying
    snap = v.commander.last
    speeds = snap.state.rotor_speeds
    assert speeds.min() > 100.0  # hovering
    low, high = wire(*telemetry.build(ID_ESC_STATUS, snap))
    assert low.rpm + high.rpm == rpm_from_rad_s(speeds)
    assert (low.index, high.index) == (0, 4) and low.time_usec == int(round(snap.t * 1e6))
    assert low.voltage == [0.0] * 4 and high.current == [0.0] * 4
    no_esc = dataclasses.replace(snap, state=dataclasses.replace(snap.state, rotor_speeds=np.zeros(0)))
    assert telemetry.build(ID_ESC_STATUS, no_esc) is None


def test_esc_streams_have_default_rates_and_answer_the_interval_commands() -> None:
    intervals = control_intervals(50.0)
    assert intervals[ID_ESC_INFO] == pytest.approx(1.0) and intervals[ID_ESC_STATUS] == pytest.approx(0.1)
    assert {ID_ESC_INFO, ID_ESC_STATUS} <= STREAMABLE
    b = Bench()
    assert b.result(M.MAV_CMD_SET_MESSAGE_INTERVAL, ID_ESC_STATUS, 50_000) == M.MAV_RESULT_ACCEPTED
    assert b.long(M.MAV_CMD_GET_MESSAGE_INTERVAL, ID_ESC_STATUS)[1].interval_us == 50_000
    out = b.long(M.MAV_CMD_REQUEST_MESSAGE, ID_ESC_INFO)
    assert [m.get_type() for m in out] == ["COMMAND_ACK", "ESC_INFO", "ESC_INFO"]


def test_fail_act_names_the_reaction_in_force(flying) -> None:
    v, telemetry = flying
    c = v.commander

    def fail_act() -> float:
        values = {m.name: m.value for m in telemetry.build(ID_NAMED_VALUE_FLOAT, c.last)}
        return values[fr.FAIL_ACT_NAME]
    assert fail_act() == 0.0
    c.failure_reaction = "rtl"
    try:
        assert fail_act() == fr.FAILURE_REACTIONS.index("rtl") + 1
    finally:
        c.failure_reaction = None


def test_every_reaction_the_commander_can_take_has_a_fail_act_code() -> None:
    """The reporting vocabulary is the reaction logic's (autopilot.vehicle.failure_reaction)."""
    assert set(SEVERITY) == set(fr.FAILURE_REACTIONS)
    assert all(fr.reaction_code(name) != fr.UNKNOWN_REACTION_CODE for name in SEVERITY)


# --- the ground side: schema, status fields, watch -----------------------------------------------

def esc_info(index: int, flags: list[int], count: int = 8, info: int = 0b1111) -> fr.MAVLink_esc_info_message:
    return fr.MAVLink_esc_info_message(index, 2_000_000, 9, count, 1, info, flags, [0] * 4, [2512, 32767, 0, 0])


def statustext(text: str) -> M.MAVLink_statustext_message:
    return M.MAVLink_statustext_message(M.MAV_SEVERITY_CRITICAL, text.encode(), 0, 0)


def fail_act(reaction: str | None) -> M.MAVLink_named_value_float_message:
    return M.MAVLink_named_value_float_message(2000, fr.FAIL_ACT_NAME.encode(), float(fr.reaction_code(reaction)))


def test_schema_converts_esc_info_and_esc_status() -> None:
    info, status = wire(esc_info(4, [0, 32, 0, 64], count=6, info=0b01),
                        MAVLink_esc_status_message(0, 2_000_000, [3000, 0, 3100, 3200], [0.0] * 4, [0.0] * 4))
    topic, t, f = schema.convert(info)
    assert (topic, t) == ("esc_info", 2.0)
    assert f["rotors"] == [5, 6] and f["online"] == [True, False]  # slots past count are not reported
    assert f["failure_flags"] == [0, 32] and f["failures"] == [[], ["motor_stuck"]]
    assert f["temperature_C"] == [25.12, None] and f["counter"] == 9 and f["count"] == 6
    topic, t, f = schema.convert(status)
    assert (topic, t) == ("esc_status", 2.0) and f["rotors"] == [1, 2, 3, 4] and f["rpm"][2] == 3100
    assert f["omega_rad_s"][0] == pytest.approx(3000 * 2 * np.pi / 60)
    assert {"esc_info", "esc_status"} <= set(schema.TOPICS)


def test_motor_failures_follow_the_texts_the_flags_and_fail_act() -> None:
    late = schema.MotorFailures()  # a bridge that joined after the STATUSTEXT: the flags tell the set
    assert late.absorb(wire(esc_info(0, [0, 0, 64, 0]))[0])
    assert late.fields() == {"failed_motors": {"3": "failed"}, "failure_reaction": None}
    m = schema.MotorFailures()
    assert m.absorb(wire(statustext("Motor 3 failure: off"))[0])
    assert not m.absorb(wire(esc_info(0, [0, 0, 64, 0]))[0])  # the flags agree: no change, the kind kept
    assert m.absorb(wire(esc_info(4, [0, 32, 0, 0]))[0])
    assert m.absorb(wire(statustext("Motor 8 failure: efficiency, reallocated"))[0])
    assert m.absorb(wire(esc_info(4, [0, 32, 0, 0]))[0])  # rotor 8's flags clear: healthy by the flags
    assert not m.absorb(wire(statustext("Motors armed"))[0])
    assert m.absorb(wire(fail_act("rtl"))[0])
    assert not m.absorb(wire(M.MAVLink_named_value_float_message(2000, b"LOOP_P99", 3.0))[0])
    assert m.fields() == {"failed_motors": {"3": "off", "6": "stuck"}, "failure_reaction": "rtl"}
    assert m.absorb(wire(statustext("Motor 3 healthy again"))[0])
    assert m.absorb(wire(esc_info(4, [0, 0, 0, 0]))[0])
    assert m.fields() == {"failed_motors": {}, "failure_reaction": "rtl"}


def test_watch_line_shows_the_failed_motors_and_the_reaction() -> None:
    assert zenoh_commands.failure_summary({"failed_motors": {}, "failure_reaction": None}) is None
    assert zenoh_commands.failure_summary({}) is None
    status = {"armed": True, "landed_state": 2, "landed": "in_air", "mode": "AUTO.RTL",
              "failed_motors": {"10": "slow", "3": "off"}, "failure_reaction": "rtl"}
    assert zenoh_commands.failure_summary(status) == "motors: 3 off, 10 slow; reaction: rtl"
    assert zenoh_commands.failure_summary({"failed_motors": {}, "failure_reaction": "land"}) == \
        "motors: ok; reaction: land"
    console = zenoh_commands.WatchConsole()
    console.latest[1] = {"status": status}
    (line,) = console.lines()
    assert "AUTO.RTL" in line and "motors: 3 off, 10 slow; reaction: rtl" in line
