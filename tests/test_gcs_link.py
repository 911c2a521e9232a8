"""GcsLink over real UDP sockets with an in-process vehicle: heartbeat, endpoints answering the
last talker, streams at their rates stamped with simulated time, a whole mission flown."""
from __future__ import annotations

import math
import socket
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink

from autopilot.gcs.link import BURST, QUEUE_MAX, EndpointConfig, GcsLink, default_endpoints, parse_endpoint
from autopilot.gcs.telemetry import loop_timing
from autopilot.vehicle.modes import FlightMode
from gcs_inprocess import InProcessVehicle
from octo_core.loop_stats import LoopStats
from octo_core.mission_wire import MAV_CMD_OCTO_CIRCLE

M = mavlink


class Client:
    """A bare MAVLink 2 client (sysid 255, component 190) on its own UDP socket."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.mav = M.MAVLink(None, 255, 190)
        self.mav.robust_parsing = True
        self.got: list[M.MAVLink_message] = []

    def send(self, msg: M.MAVLink_message, port: int) -> None:
        self.sock.sendto(msg.pack(self.mav), ("127.0.0.1", port))

    def drain(self) -> list[M.MAVLink_message]:
        new = []
        while True:
            try:
                data = self.sock.recv(65536)
            except BlockingIOError:
                break
            new += [m for m in (self.mav.parse_buffer(data) or []) if m.get_type() != "BAD_DATA"]
        self.got += new
        return new

    def close(self) -> None:
        self.sock.close()


@pytest.fixture
def rig():
    v = InProcessVehicle(speedup=1e9)  # the fake wall clock barely moves: heartbeats come from real time
    client = Client()
    link = GcsLink(v.commander, [EndpointConfig("127.0.0.1", 0, "127.0.0.1", client.port, 50.0)],
                   clock=time.monotonic)
    port = link.endpoints["ep0"].address[1]
    yield v, link, client, port
    link.close()
    client.close()


def step(v: InProcessVehicle, link: GcsLink, seconds: float) -> None:
    v.link = link
    v.run(seconds)


def test_endpoint_strings_and_instances() -> None:
    eps = default_endpoints(2)
    assert [(e.bind_port, e.remote_port, e.rate_hz) for e in eps] == [(18572, 14550, 10.0), (14582, 14542, 50.0)]
    e = parse_endpoint("udp:0.0.0.0:15000:10.0.0.2:15001:25")
    assert (e.bind_host, e.bind_port, e.remote_host, e.remote_port, e.rate_hz) == ("0.0.0.0", 15000, "10.0.0.2",
                                                                                  15001, 25.0)
    assert parse_endpoint("udp:127.0.0.1:1:127.0.0.1:2").rate_hz == 50.0
    for bad in ("tcp:1:2:3:4", "udp:a:b:c:d", "udp:h:1:h", "udp:h:1:h:70000"):
        with pytest.raises(ValueError):
            parse_endpoint(bad)


def test_heartbeat_streams_and_answering_the_last_talker(rig) -> None:
    v, link, client, port = rig
    step(v, link, 2.0)  # before the client talks: sent to the default remote (the client)
    got = client.drain()
    hb = [m for m in got if m.get_type() == "HEARTBEAT"]
    assert hb and hb[0].type == M.MAV_TYPE_OCTOROTOR and hb[0].autopilot == M.MAV_AUTOPILOT_GENERIC
    assert hb[0].get_srcSystem() == 1 and hb[0].get_srcComponent() == M.MAV_COMP_ID_AUTOPILOT1
    assert hb[0].base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and hb[0].system_status == M.MAV_STATE_STANDBY
    assert hb[0].custom_mode == 4 << 16 | 3 << 24  # AUTO.LOITER
    att = [m for m in got if m.get_type() == "ATTITUDE"]
    assert 95 <= len(att) <= 101  # 50 Hz of simulated time over 2 s
    stamps = [m.time_boot_ms for m in att]
    assert all(b - a == 20 for a, b in zip(stamps, stamps[1:]))
    lpn = {m.time_boot_ms for m in got if m.get_type() == "LOCAL_POSITION_NED"}
    assert set(stamps) == lpn  # the control streams travel together
    assert {m.get_type() for m in got} >= {"SYS_STATUS", "EXTENDED_SYS_STATE", "GLOBAL_POSITION_INT", "GPS_RAW_INT",
                                          "ACTUATOR_OUTPUT_STATUS", "POSITION_TARGET_LOCAL_NED", "DEBUG_FLOAT_ARRAY",
                                          "ATTITUDE_QUATERNION", "SERVO_OUTPUT_RAW", "MISSION_CURRENT"}
    dbg = next(m for m in got if m.get_type() == "DEBUG_FLOAT_ARRAY")
    assert dbg.name == "ABSMC" and dbg.array_id == 1
    # a second client on another port talks: the endpoint answers it
    other = Client()
    try:
        other.send(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0,
                                                  M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0), port)
        time.sleep(0.01)
        step(v, link, 0.02)
        types = [m.get_type() for m in other.drain()]
        assert "COMMAND_ACK" in types and "AUTOPILOT_VERSION" in types
    finally:
        other.close()


def test_mission_flown_through_the_link(rig) -> None:
    v, link, client, port = rig
    step(v, link, 0.2)
    items = [M.MAVLink_mission_item_int_message(1, 1, 0, M.MAV_FRAME_LOCAL_NED, MAV_CMD_OCTO_CIRCLE, 1, 1,
                                                0.25, 10.0, 1.0, 0.0, 0, 0, -2.0, 0),
             M.MAVLink_mission_item_int_message(1, 1, 1, M.MAV_FRAME_LOCAL_NED, M.MAV_CMD_NAV_LAND, 0, 1,
                                                0, 0, 0, math.nan, 0, 2500, 0.0, 0)]

    def exchange(msg: M.MAVLink_message, want: str, seconds: float = 0.2) -> M.MAVLink_message:
        client.drain()
        client.got.clear()
        client.send(msg, port)
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline:
            time.sleep(0.001)
            step(v, link, 0.002)
            for m in client.drain():
                if m.get_type() == want:
                    return m
        raise AssertionError(f"no {want}")

    req = exchange(M.MAVLink_mission_count_message(1, 1, 2, 0), "MISSION_REQUEST_INT")
    assert req.seq == 0
    assert exchange(items[0], "MISSION_REQUEST_INT").seq == 1
    assert exchange(items[1], "MISSION_ACK").type == M.MAV_MISSION_ACCEPTED
    value = exchange(M.MAVLink_param_set_message(1, 1, b"MIS_LAND_SPD", 1.0, M.MAV_PARAM_TYPE_REAL32), "PARAM_VALUE")
    assert value.param_id == "MIS_LAND_SPD" and value.param_value == 1.0
    assert exchange(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0),
                    "COMMAND_ACK").result == M.MAV_RESULT_ACCEPTED
    assert exchange(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_MISSION_START, 0, 0, 0, 0, 0, 0, 0, 0),
                    "COMMAND_ACK").result == M.MAV_RESULT_ACCEPTED
    hb = link.heartbeat()
    assert hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED and hb.system_status == M.MAV_STATE_ACTIVE
    assert hb.custom_mode == 4 << 16 | 4 << 24  # AUTO.MISSION
    client.got.clear()
    for _ in range(30):
        step(v, link, 1.0)
        client.drain()
        if not v.commander.armed:
            break
    reached = [m.seq for m in client.got if m.get_type() == "MISSION_ITEM_REACHED"]
    assert reached == [0, 1]
    current = [m for m in client.got if m.get_type() == "MISSION_CURRENT"]
    assert any(m.seq == 1 for m in current) and current[-1].mission_state == M.MISSION_STATE_COMPLETE
    texts = [m.text for m in client.got if m.get_type() == "STATUSTEXT"]
    assert "Mission complete" in texts and "Disarmed (landed)" in texts


def test_a_flood_of_parameter_list_requests_queues_at_most_queue_max(rig) -> None:
    _, link, client, port = rig
    request = M.MAVLink_param_request_list_message(1, 1)
    for _ in range(3):
        for _ in range(30):  # 30 lists of 57 parameters a poll, 20 answers sent
            client.send(request, port)
        link.poll()
    queue = link.endpoints["ep0"].queue
    assert len(queue) == QUEUE_MAX - BURST  # full, then one burst sent
    assert queue[-1].param_index == len(link.params.table) - 1  # the newest kept


def test_loop_timing_values_over_a_window() -> None:
    stats = LoopStats(0.002)
    for k in range(20000):
        late = 0.001 if k < 10000 else 0.0  # the first half ran 1 ms late every tick
        stats.tick(k * 0.002 + late * (k % 2), 0.0001)
    values = loop_timing(stats)
    assert values["LOOP_P99"] == pytest.approx(0.0, abs=1e-6)  # only the last 5000 ticks count
    assert values["LOOP_CMP"] == pytest.approx(0.1)
    assert values["LOOP_OVR"] == 0.0 and values["LOOP_FS"] == 0.0


@pytest.mark.parametrize("argv", [["--demo", "circle", "--gcs", "udp:127.0.0.1:0:127.0.0.1:9"],
                                  ["--gcs", "udp:127.0.0.1:x:127.0.0.1:9"], ["--instance", "-1"]])
def test_autopilot_refuses_bad_gcs_options(argv: list[str], capsys) -> None:
    from autopilot.main import main
    assert main(["--connect-timeout", "0.1", *argv]) == 2
    assert "error" in capsys.readouterr().err


def test_param_set_is_echoed_to_every_ground_station() -> None:
    """PARAM_SET: "acknowledge ... by broadcasting a PARAM_VALUE message (broadcasting ensures
    that multiple GCS all have an up-to-date list)" (common.xml). A QGroundControl on the GCS
    endpoint sees what a MAVSDK script on the API endpoint set; other requests stay private."""
    v = InProcessVehicle(speedup=1e9)
    qgc, script = Client(), Client()
    link = GcsLink(v.commander, [EndpointConfig("127.0.0.1", 0, "127.0.0.1", qgc.port, 10.0),
                                 EndpointConfig("127.0.0.1", 0, "127.0.0.1", script.port, 50.0)], clock=time.monotonic)
    try:
        api_port = link.endpoints["ep1"].address[1]
        script.send(M.MAVLink_param_set_message(1, 1, b"MIS_SPEED", 3.0, M.MAV_PARAM_TYPE_REAL32), api_port)
        script.send(M.MAVLink_param_request_read_message(1, 1, b"MIS_TKO_ALT", -1), api_port)
        time.sleep(0.01)
        step(v, link, 0.02)
        for who in (qgc, script):
            values = [(m.param_id, m.param_value) for m in who.drain() if m.get_type() == "PARAM_VALUE"]
            assert ("MIS_SPEED", 3.0) in values
            assert any(name == "MIS_TKO_ALT" for name, _ in values) == (who is script)
    finally:
        link.close()
        qgc.close()
        script.close()


def test_a_refused_arm_explains_itself_before_its_ack(rig) -> None:
    """The STATUSTEXT "Arming denied: ..." reaches the client before the COMMAND_ACK it explains,
    and the answer is TEMPORARILY_REJECTED (PX4's and the spec's "retry later")."""
    v, link, client, port = rig
    step(v, link, 0.2)
    client.drain()
    v.commander.mode = FlightMode.AUTO_MISSION  # with no mission: a pre-arm check fails
    client.send(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0), port)
    time.sleep(0.01)
    step(v, link, 0.02)
    got = [m for m in client.drain() if m.get_type() in ("STATUSTEXT", "COMMAND_ACK")]
    kinds = [m.get_type() for m in got]
    ack_at = kinds.index("COMMAND_ACK")
    assert got[ack_at].result == M.MAV_RESULT_TEMPORARILY_REJECTED
    assert any(m.get_type() == "STATUSTEXT" and m.text.startswith("Arming denied: no mission") for m in got[:ack_at])


def test_ready_to_arm_is_announced_once_when_the_checks_pass(rig) -> None:
    v, link, client, port = rig
    step(v, link, 2.5)  # heartbeats at 1 Hz of wall time: the checks pass from the first tick
    texts = [m.text for m in client.drain() if m.get_type() == "STATUSTEXT"]
    assert texts.count("Ready to arm") == 1, texts
    v.commander.mode = FlightMode.AUTO_MISSION  # no mission: not armable any more
    time.sleep(1.05)  # the check runs with the heartbeat, once a second of wall time
    step(v, link, 0.02)
    v.commander.mode = FlightMode.AUTO_LOITER
    time.sleep(1.05)
    step(v, link, 0.02)
    texts = [m.text for m in client.drain() if m.get_type() == "STATUSTEXT"]
    assert texts.count("Ready to arm") == 1, texts  # armable again: said again
