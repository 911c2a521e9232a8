"""Nothing a peer sends breaks a process. The GCS link: every message type of the common
dialect with odd field values (NaN, ±inf, extremes of each integer type), and well-formed
uploads of odd missions that are then flown. The simulator link: odd actuator commands,
states and requests into octo-sitl's session and the autopilot's state decoder. Each message
goes through the wire (packed, parsed) first, so its values are ones a peer could really send.
Handling must not raise and must not warn (a RuntimeWarning is how NaN arithmetic shows), and
the vehicle's state and the controller's output stay finite.
"""
from __future__ import annotations

import io
import math
import random
import socket
import time
import types
import warnings

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from autopilot.gcs.commands import RULES
from autopilot.gcs.link import EndpointConfig, GcsLink
from autopilot.gcs.peer import Peer
from autopilot.sim_link import StateDecoder
from autopilot.vehicle.mission import SUPPORTED_COMMANDS
from gcs_inprocess import InProcessVehicle, circle_mission
from octo_core.airframe import load_airframe
from octo_core.geodesy import DEFAULT_HOME, LocalTangentPlane
from octo_core.protocol import ARM_FORCE_MAGIC
from octo_core.sim_link_messages import MAVLink_esc_status_message, register_esc_status
from octo_core.transport import LinkCounters
from sitl.plant import Plant
from sitl.server_loop import ServerOptions, SimulatorServer
from sitl.session import SessionConfig, SimulatorSession

M = mavlink
GCS = Peer("ep0", 255, 190)
ODD_FLOATS = (0.0, -0.0, 1.0, -1.0, math.nan, math.inf, -math.inf, 1e38, -1e38, 3.4e38, 1e-45,
              65536.0, 67371008.0, 4.0, 6.0, 400.0, 31000.0, 31001.0)
PARAM_NAMES = ("ABSMC_EPS", "ABSMC_K1X", "COM_DL_LOSS_T", "MIS_TKO_ALT", "SR0_HZ", "X", "")
# the commands the autopilot acts on, and a few it does not
COMMANDS = (400, 22, 21, 20, 300, 176, 179, 192, 224, 178, 410, 512, 511, 510, 520, 11, 16, 17, 19,
            31000, 31001, 246, 252)
# the messages it handles; any other type of the dialect is drawn 15 % of the time
HANDLED = (M.MAVLink_command_long_message, M.MAVLink_command_int_message, M.MAVLink_set_mode_message,
           M.MAVLink_mission_count_message, M.MAVLink_mission_item_int_message, M.MAVLink_mission_item_message,
           M.MAVLink_mission_request_int_message, M.MAVLink_mission_request_message,
           M.MAVLink_mission_request_list_message, M.MAVLink_mission_set_current_message,
           M.MAVLink_mission_clear_all_message, M.MAVLink_mission_ack_message,
           M.MAVLink_param_request_list_message, M.MAVLink_param_request_read_message,
           M.MAVLink_param_set_message, M.MAVLink_set_position_target_local_ned_message,
           M.MAVLink_heartbeat_message)


def odd_value(rng: random.Random, ftype: str, length: int):
    """A value of a field's MAVLink type, often at an edge."""
    if ftype == "char":
        return "".join(rng.choice("ABCDEFGHIJKLMNOPQRSTUVWXYZ_0123456789") for _ in range(rng.randint(0, length or 1))
                       ).encode()

    def one():
        if ftype in ("float", "double"):
            return rng.choice(ODD_FLOATS) if rng.random() < 0.6 else rng.uniform(-1e6, 1e6)
        bits = int("".join(ch for ch in ftype if ch.isdigit()))
        lo, hi = (0, (1 << bits) - 1) if ftype.startswith("uint") else (-(1 << bits - 1), (1 << bits - 1) - 1)
        return rng.choice((lo, hi, 0, 1, 2, 3, 4, 5, 6, 100, rng.randint(lo, hi)))
    return [one() for _ in range(length)] if length else one()


def odd_message(rng: random.Random, handled: tuple = HANDLED) -> mavlink.MAVLink_message | None:
    """A message as a peer could send it (packed and parsed again), or None if it cannot be packed."""
    cls = rng.choice(handled) if rng.random() < 0.85 else rng.choice(list(M.mavlink_map.values()))
    types = dict(zip(cls.fieldnames, cls.fieldtypes))
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
    kw = {name: odd_value(rng, types[name], lengths[name]) for name in cls.fieldnames}
    if "target_system" in kw and rng.random() < 0.8:
        kw["target_system"], kw["target_component"] = 1, rng.choice((0, 1))
    if cls in (M.MAVLink_command_long_message, M.MAVLink_command_int_message) and rng.random() < 0.8:
        kw["command"] = rng.choice(COMMANDS)
    if "param_id" in kw and rng.random() < 0.7:
        kw["param_id"] = rng.choice(PARAM_NAMES).encode()
    sender = M.MAVLink(None, rng.choice((255, 245, 1)), rng.choice((190, 1, 0)))
    try:
        wire = cls(**kw).pack(sender)
    except Exception:  # a value pymavlink itself refuses to pack (e.g. an enum-typed array): no peer sends it
        return None
    parsed = M.MAVLink(None, 2, 2).parse_buffer(bytes(wire)) or []
    return parsed[0] if parsed else None


def vehicle() -> tuple[InProcessVehicle, GcsLink]:
    v = InProcessVehicle(speedup=1e9)
    link = GcsLink(v.commander, [EndpointConfig("127.0.0.1", 0, "127.0.0.1", 9, 50.0)], clock=time.monotonic)
    v.link = link
    v.run(0.1)
    return v, link


def assert_finite(v: InProcessVehicle) -> None:
    """Every reference the Commander gave, the controller's last output and the plant's state."""
    s = v.plant.measured()
    assert np.all(np.isfinite(np.r_[s.position_ned, s.velocity_ned, s.quaternion, s.body_rates]))
    assert np.all(np.isfinite(v.controller.out))
    assert np.all(np.isfinite(np.array(v.log_ref)))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_every_message_type_with_odd_values_is_handled_without_error(seed: int) -> None:
    rng = random.Random(seed)
    v, link = vehicle()
    handled = 0
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", RuntimeWarning)
            for i in range(3000):
                msg = odd_message(rng)
                if msg is None:
                    continue
                link.dispatch(msg, Peer("ep0", msg.get_srcSystem(), msg.get_srcComponent()), time.monotonic())
                handled += 1
                if i % 50 == 0:
                    v.run(0.02)  # the vehicle flies whatever it was told, between the messages
            v.run(1.0)
        assert handled > 2500
        assert_finite(v)
        before = link.commands.ack_count
        link.dispatch(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0,
                                                     M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0),
                      GCS, time.monotonic() + 10.0)
        assert link.commands.acks_since(before) == [(M.MAV_CMD_REQUEST_MESSAGE, M.MAV_RESULT_ACCEPTED)]  # still serving
    finally:
        link.close()


def odd_mission(rng: random.Random) -> list[mavlink.MAVLink_message]:
    """1-4 items of the commands the autopilot flies, in any frame, with odd parameters; half of
    them after a NAV_TAKEOFF to 2 m, as real missions begin (a first item that does not leave
    the ground is refused: autopilot/vehicle/feasibility.py)."""
    lat7, lon7 = int(DEFAULT_HOME.lat_deg * 1e7), int(DEFAULT_HOME.lon_deg * 1e7)

    def param() -> float:
        return rng.choice((0.0, -1.0, math.nan, math.inf, -math.inf, 1e38, 0.5, 2.0, 10.0, 360.0, -720.0)) \
            if rng.random() < 0.2 else rng.uniform(-20.0, 20.0)
    items = []
    if rng.random() < 0.5:
        items.append(M.MAVLink_mission_item_int_message(1, 1, 0, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                                        M.MAV_CMD_NAV_TAKEOFF, 0, 1, 0, 0, 0, math.nan, 0, 0, 2.0, 0))
    for seq in range(len(items), len(items) + rng.randint(1, 4)):
        frame = rng.choice((M.MAV_FRAME_GLOBAL, M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                            M.MAV_FRAME_GLOBAL_INT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT))
        if frame == M.MAV_FRAME_LOCAL_NED:  # metres x 1e4
            x, y, z = int(rng.uniform(-30, 30) * 1e4), int(rng.uniform(-30, 30) * 1e4), -rng.uniform(0.5, 10)
        else:
            x, y, z = lat7 + rng.randint(-3000, 3000), lon7 + rng.randint(-3000, 3000), rng.uniform(0.5, 10)
        if frame in (M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT):
            z += DEFAULT_HOME.alt_m
        if rng.random() < 0.1:
            x = rng.choice((0, 2**31 - 1, -2**31))
        if rng.random() < 0.1:
            z = param()
        items.append(M.MAVLink_mission_item_int_message(1, 1, seq, frame, rng.choice(sorted(SUPPORTED_COMMANDS)),
                                                        0, 1, param(), param(), param(), param(), x, y, z, 0))
    return items


# --- garbage in every param changes nothing (issue 8, item 10) --------------------------

GARBAGE = (math.nan, math.inf, -math.inf, 1e30, -1e30, 3.4e38, 0.5)
HOLD = (1.0, 4.0, 3.0)  # DO_SET_MODE base mode 1, AUTO.LOITER: the mode the vehicle is in
# Each command with params that change nothing on a disarmed vehicle on the ground in AUTO.LOITER
# with a mission at item 0 (no-ops, or refused for being disarmed), and, from the MAVLink spec
# (common.xml), the params where NaN has a meaning (p: "use the default / here / unused";
# reserved and empty params take it as "unused", as MAVSDK sends them) and those that are a
# real number (0.5 is a value there, not a fraction of an integer). Those cases are not sent.
R7 = "1234567"
SPEC: dict[int, tuple[tuple[float, ...], str, str]] = {  # baseline p1-p7, NaN-ok params, real params
    M.MAV_CMD_COMPONENT_ARM_DISARM: ((0, 0, 0, 0, 0, 0, 0), "234567", ""),
    M.MAV_CMD_NAV_TAKEOFF: ((0, 0, 0, math.nan, math.nan, math.nan, 3.0), R7, "14567"),
    M.MAV_CMD_NAV_LAND: ((0, 0, 0, math.nan, math.nan, math.nan, math.nan), R7, "14567"),
    M.MAV_CMD_NAV_RETURN_TO_LAUNCH: ((0, 0, 0, 0, 0, 0, 0), R7, ""),
    M.MAV_CMD_MISSION_START: ((0, 0, 0, 0, 0, 0, 0), R7, ""),
    M.MAV_CMD_DO_SET_MODE: (HOLD + (0, 0, 0, 0), "4567", ""),
    M.MAV_CMD_DO_REPOSITION: ((-1, 1, 0, math.nan, 47.3977, 8.5456, 490.0), R7, "134567"),
    M.MAV_CMD_DO_SET_MISSION_CURRENT: ((0, 0, 0, 0, 0, 0, 0), "234567", ""),
    M.MAV_CMD_DO_CHANGE_SPEED: ((1, -1, -1, 0, 0, 0, 0), "134567", "23"),
    M.MAV_CMD_GET_HOME_POSITION: ((0, 0, 0, 0, 0, 0, 0), R7, ""),
    M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: ((1, 0, 0, 0, 0, 0, 0), R7, ""),
    M.MAV_CMD_REQUEST_MESSAGE: ((M.MAVLINK_MSG_ID_HOME_POSITION, 0, 0, 0, 0, 0, 0), "234567", ""),
    M.MAV_CMD_SET_MESSAGE_INTERVAL: ((M.MAVLINK_MSG_ID_ATTITUDE, 0, 0, 0, 0, 0, 0), "34567", "2"),
    M.MAV_CMD_GET_MESSAGE_INTERVAL: ((M.MAVLINK_MSG_ID_ATTITUDE, 0, 0, 0, 0, 0, 0), "234567", ""),
    31000: ((0, 0, 0, 0, 0, 0, 0), "", ""),  # not a command: UNSUPPORTED, and nothing changes either
}


def _snapshot(v: InProcessVehicle, link: GcsLink) -> tuple:
    """Everything a command could change: arm state, mode, mission, every parameter, overrides, streams."""
    c = v.commander
    return (c.armed, c.mode, c.store.items, c.store.current, c.mission_started, list(link.params.table.values),
            vars(c.speeds).copy(), {k: s.intervals.copy() for k, s in link.schedulers.items()})


def _garbage_cases(command: int, long: bool) -> list[tuple[str, tuple[float, ...]]]:
    """(what, params) for each garbage value in each param (p1-p4 and z for COMMAND_INT) and in all at once."""
    base, nan_ok, real = SPEC[command]
    slots = "1234567" if long else "12347"
    cases = []
    def harmless(g: float, slot: str) -> bool:
        return (math.isnan(g) and slot in nan_ok) or (g == 0.5 and slot in real)
    for g in GARBAGE:
        for slot in slots:
            if not harmless(g, slot):
                cases.append((f"p{slot}={g:g}", tuple(g if str(i + 1) == slot else b for i, b in enumerate(base))))
        if not all(harmless(g, slot) for slot in slots):
            cases.append((f"all={g:g}", tuple(g if str(i + 1) in slots else b for i, b in enumerate(base))))
    return cases


def _command(command: int, params: tuple[float, ...], long: bool) -> mavlink.MAVLink_message:
    if long:
        return M.MAVLink_command_long_message(1, 1, command, 0, *params)
    return M.MAVLink_command_int_message(1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, command, 0, 0, *params[:4], 0, 0,
                                         params[6])


def _acks(link: GcsLink, msg: mavlink.MAVLink_message, now: float) -> list[tuple[int, int]]:
    before = link.commands.ack_count
    link.dispatch(wire(msg), GCS, now)
    return link.commands.acks_since(before)


def wire(msg: mavlink.MAVLink_message) -> mavlink.MAVLink_message:
    """Packed and parsed again: float32 as a peer sends it."""
    return M.MAVLink(None, 2, 2).parse_buffer(bytes(msg.pack(M.MAVLink(None, 255, 190))))[0]


def test_every_command_with_garbage_in_any_param_is_denied_and_changes_nothing() -> None:
    """The issue's target: NaN (where it means nothing), ±inf, ±1e30, 3.4e38 and fractions
    (where an integer or an enum is meant) in every param of every command the link handles,
    one at a time and all at once, over COMMAND_LONG and COMMAND_INT: DENIED (UNSUPPORTED for
    a command it does not handle), and the arm state, mode, mission and parameters as before."""
    assert set(RULES) <= set(SPEC)  # a command added to the link must be added here too
    v, link = vehicle()
    try:
        v.upload(circle_mission())
        before = _snapshot(v, link)
        sent = 0
        for command, long in ((c, lg) for c in SPEC for lg in (True, False)):
            for what, params in _garbage_cases(command, long):
                acks = _acks(link, _command(command, params, long), time.monotonic() + 3.0 * sent)
                expected = M.MAV_RESULT_DENIED if command in RULES else M.MAV_RESULT_UNSUPPORTED
                assert acks == [(command, expected)], (command, long, what)
                assert _snapshot(v, link) == before, (command, long, what)
                sent += 1
        assert sent > 700
    finally:
        link.close()


@pytest.mark.parametrize("p1", GARBAGE + (2.0, -1.0, 1.0 + 1e-7))
def test_garbage_never_disarms_an_armed_vehicle(p1: float) -> None:
    v, link = vehicle()
    try:
        assert v.commander.arm() == M.MAV_RESULT_ACCEPTED
        before = _snapshot(v, link)
        cases = [("p1", (p1, 0, 0, 0, 0, 0, 0)), ("p1 forced", (p1, ARM_FORCE_MAGIC, 0, 0, 0, 0, 0))]
        cases += [(f"p{i + 2}", tuple(1.0 if j == 0 else (p1 if j == i + 1 else 0.0) for j in range(7)))
                  for i in range(6)]  # arm (a no-op) with garbage elsewhere
        for n, (what, params) in enumerate(cases):
            acks = _acks(link, _command(M.MAV_CMD_COMPONENT_ARM_DISARM, params, True), time.monotonic() + 3.0 * n)
            harmless = math.isnan(p1) and not what.startswith("p1")  # NaN in p2-p7: unused, arming again a no-op
            assert acks == [(M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_RESULT_ACCEPTED if harmless
                             else M.MAV_RESULT_DENIED)], what
            assert _snapshot(v, link) == before and v.commander.armed, what
    finally:
        link.close()


def test_garbage_parameter_values_and_modes_change_nothing() -> None:
    """PARAM_SET of NaN, ±inf, ±1e30, 3.4e38 to every parameter (and 0.5 to the integer and enum
    ones), in REAL32 and in another type; SET_MODE and MISSION_SET_CURRENT with odd integers."""
    v, link = vehicle()
    try:
        v.upload(circle_mission())
        before = _snapshot(v, link)
        table = link.params.table
        sent = 0
        for d in table.defs:
            for g in GARBAGE:
                if g == 0.5 and not d.integer:
                    continue
                for ptype in (M.MAV_PARAM_TYPE_REAL32, M.MAV_PARAM_TYPE_INT32):
                    link.dispatch(wire(M.MAVLink_param_set_message(1, 1, d.name.encode(), g, ptype)), GCS,
                                  time.monotonic())
                    assert _snapshot(v, link) == before, (d.name, g, ptype)
                    sent += 1
        for base, custom in ((0, 4 << 16 | 4 << 24), (M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 1 << 16),
                             (M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 0xFFFFFFFF), (255, 0x00FF0000)):
            assert _acks(link, M.MAVLink_set_mode_message(1, base, custom), time.monotonic()) == \
                [(M.MAV_CMD_DO_SET_MODE, M.MAV_RESULT_DENIED)]
            assert _snapshot(v, link) == before, (base, custom)
        link.dispatch(wire(M.MAVLink_mission_set_current_message(1, 1, 0xFFFF)), GCS, time.monotonic())
        assert _snapshot(v, link) == before
        assert sent > 400
    finally:
        link.close()


def test_well_formed_uploads_of_odd_missions_are_flown_or_refused() -> None:
    rng = random.Random(7)
    flown = 0
    for _ in range(100):
        v, link = vehicle()
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("error", RuntimeWarning)
                items = odd_mission(rng)
                link.dispatch(M.MAVLink_mission_count_message(1, 1, len(items), 0), GCS, time.monotonic())
                for item in items:
                    link.dispatch(item, GCS, time.monotonic())
                if len(v.commander.store.items) != len(items):
                    continue  # refused (the protocol tests check which result); nothing to fly
                for command, p1 in ((M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0), (M.MAV_CMD_MISSION_START, 0.0)):
                    link.dispatch(M.MAVLink_command_long_message(1, 1, command, 0, p1, 0, 0, 0, 0, 0, 0),
                                  GCS, time.monotonic())
                v.run(4.0)
                assert_finite(v)
                flown += 1
        finally:
            link.close()
    assert flown >= 8  # enough of them were accepted to exercise the executor


def test_a_handler_error_is_counted_and_the_link_keeps_serving(monkeypatch) -> None:
    """The safety net behind the validation: a message whose handling raises (a bug) is
    dropped and reported, and the next message is served."""
    v = InProcessVehicle(speedup=1e9)
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    gcs.settimeout(2.0)
    logged: list[str] = []
    link = GcsLink(v.commander, [EndpointConfig("127.0.0.1", 0, "127.0.0.1", gcs.getsockname()[1], 10.0)],
                   log=logged.append)
    try:
        def broken(msg, peer) -> bool:
            raise ZeroDivisionError("a bug")
        monkeypatch.setattr(link.params, "handle", broken)
        mav = M.MAVLink(None, 255, 190)
        address = link.endpoints["ep0"].address
        gcs.sendto(M.MAVLink_param_request_read_message(1, 1, b"ABSMC_EPS", -1).pack(mav), address)
        gcs.sendto(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0,
                                                  0).pack(mav), address)
        deadline = time.monotonic() + 2.0
        acks: list = []
        while not acks and time.monotonic() < deadline:
            link.poll()
            try:
                data = gcs.recv(65536)
            except TimeoutError:
                continue
            acks = [m for m in mav.parse_buffer(data) or [] if m.get_type() == "COMMAND_ACK"]
        assert link.handler_errors == 1
        assert len(logged) == 1 and "PARAM_REQUEST_READ" in logged[0] and "ZeroDivisionError" in logged[0]
        assert acks and acks[0].command == M.MAV_CMD_COMPONENT_ARM_DISARM  # the next one was served
    finally:
        link.close()
        gcs.close()


# what crosses the simulator link, and a command octo-sitl answers
SIM_LINK = (M.MAVLink_hil_actuator_controls_message, M.MAVLink_heartbeat_message, M.MAVLink_odometry_message,
            M.MAVLink_hil_state_quaternion_message, M.MAVLink_hil_sensor_message, M.MAVLink_hil_gps_message,
            MAVLink_esc_status_message, M.MAVLink_extended_sys_state_message, M.MAVLink_command_long_message)


@pytest.mark.parametrize("seed", [0, 1])
def test_odd_simulator_link_messages_are_counted_or_ignored(seed: int) -> None:
    """octo-sitl's session and the autopilot's StateDecoder: no error, no warning; the plant,
    stepped with whatever command was accepted, stays finite; what the decoder hands the
    loop is either rejected or a finite state."""
    register_esc_status()  # so that the fuzzer's own parser knows ESC_STATUS too
    rng = random.Random(seed)
    airframe = load_airframe()
    ltp = LocalTangentPlane(DEFAULT_HOME)
    session = SimulatorSession(Plant(airframe), airframe, ltp, config=SessionConfig(1000.0, 500.0, lockstep=True))
    decoder = StateDecoder(ltp, airframe.n_rotors)
    samples = 0
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        for i in range(3000):
            msg = odd_message(rng, SIM_LINK)
            if msg is None:
                continue
            for reply in session.handle(msg):
                assert reply.get_type() == "COMMAND_ACK"
            sample = decoder.handle(msg)
            if sample is not None and sample.state is not None:
                s = sample.state
                assert np.all(np.isfinite(np.r_[s.position_ned, s.velocity_ned, s.quaternion, s.body_rates]))
                samples += 1
            if i % 10 == 0:  # the plant's own states go to the decoder too, between the odd ones
                for state_msg in session.pending_batch():
                    sample = decoder.handle(state_msg)
                    samples += sample is not None and sample.state is not None
                session.advance()
    assert samples > 0 and decoder.counters.rejected > 0
    assert session.counters.rejected_commands > 0 and session.counters.answers > 0
    assert np.all(np.isfinite(session.plant.truth_array())) and np.all(np.isfinite(session.command))


class _ScriptedPort:
    """A MavlinkPort stand-in that delivers given messages once and records what is sent."""

    def __init__(self, msgs: list) -> None:
        self.link = types.SimpleNamespace(generation=0, connected=True)
        self.msgs, self.sent = msgs, []
        self.counters = LinkCounters()

    def receive(self, timeout_s: float, spin_s: float = 0.0) -> list:
        msgs, self.msgs = self.msgs, []
        return msgs

    def send(self, *msgs) -> bool:
        self.sent += msgs
        return True


def test_octo_sitl_drops_a_message_whose_handling_raises_and_serves_the_next(monkeypatch) -> None:
    airframe = load_airframe()
    session = SimulatorSession(Plant(airframe), airframe, LocalTangentPlane(DEFAULT_HOME))
    interval = M.MAVLink_command_long_message(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 331, 4000, 0, 0, 0, 0, 0)
    port = _ScriptedPort([M.MAVLink_heartbeat_message(14, 0, 0, 0, 3, 3), interval])
    out = io.StringIO()
    srv = SimulatorServer(session, port, ServerOptions(listen=None, status_interval_s=1e9), out=out)
    handle = session.handle

    def broken_on_heartbeats(msg):
        if msg.get_type() == "HEARTBEAT":
            raise ZeroDivisionError("a bug")
        return handle(msg)
    monkeypatch.setattr(session, "handle", broken_on_heartbeats)
    srv._receive(0.0)
    assert session.counters.handler_errors == 1
    assert "dropped a HEARTBEAT" in out.getvalue() and "ZeroDivisionError" in out.getvalue()
    assert [m.get_type() for m in port.sent] == ["COMMAND_ACK"]  # the next message was served
    assert "handler_errors=1" in srv.status_line()
