"""The ground client against a small fake autopilot over UDP loopback: mission protocol (lossy too),
commands, the protocol state machines on their own, and `octo-gcs upload|download|clear|fly`."""
from __future__ import annotations

import math
import os
import random
import select
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field

import pytest
from pymavlink.dialects.v20 import common as mavlink

from gcs_tools import connection, fly_command, gcs_cli, ground_verbs
from gcs_tools import mission_files as mf
from gcs_tools import missions as ms
from gcs_tools import transfers as tr
from gcs_tools import vehicle as vh
from gcs_tools.telemetry_schema import px4_mode
from octo_core.geodesy import DEFAULT_HOME
from octo_core.protocol import ARM_FORCE_MAGIC
from processes import free_port

pytestmark = pytest.mark.timeout(60)
REREQUEST_S = 0.2
AUTO_LOITER, AUTO_MISSION = px4_mode(4, 3), px4_mode(4, 4)


@dataclass
class FakeConfig:
    """What the fake autopilot does differently from a well-behaved one."""

    loss: float = 0.0  # probability of dropping each packet, each way
    seed: int = 1
    reject_item: dict[int, int] = field(default_factory=dict)  # seq -> MAV_MISSION_RESULT
    count_result: int | None = None  # answer MISSION_COUNT with this MISSION_ACK
    clear_result: int = mavlink.MAV_MISSION_ACCEPTED
    request_beyond: bool = False  # ask for an item past the end
    silent: bool = False  # never answer mission messages
    ignore_commands: int = 0  # ignore the first N COMMAND_LONGs (as if lost)
    arm_result: int = mavlink.MAV_RESULT_ACCEPTED
    arm_reason: str = ""
    arm_refusals: int | None = None  # refuse only the first N arms with arm_result (None: every one)
    reason_after_ack: bool = False  # the reason's STATUSTEXT follows the ACK, as octo-autopilot sends it
    stale_text: str = ""  # an INFO STATUSTEXT of something else, sent just before a refusal
    armable: bool = True  # SYS_STATUS says the pre-arm checks pass
    item_time_s: float = 0.15  # how long each mission item "flies"
    disarm_at_item: int | None = None  # disarm when this item starts (a failsafe)
    start_result: int | None = None  # answer MISSION_START / DO_SET_MODE with this instead


class FakeAutopilot:
    """A PX4-like autopilot in a thread: HEARTBEAT, mission server (re-requests on timeout, ignores
    repeated items, re-acks a repeated last item), commands, and a mission 'flown' in item_time_s steps."""

    def __init__(self, client_port: int, cfg: FakeConfig | None = None, sysid: int = 1) -> None:
        self.cfg = cfg or FakeConfig()
        self.rng = random.Random(self.cfg.seed)
        self.rng_periodic = random.Random(self.cfg.seed + 1)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.peer = ("127.0.0.1", client_port)
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
        self.mav.robust_parsing = True
        self.mission: list[ms.MissionItemInt] = []
        self.incoming: list[ms.MissionItemInt] | None = None
        self.count = 0
        self.rerequest_at = math.inf
        self.acked_last = False
        self.armed = False
        self.custom_mode = AUTO_LOITER
        self.landed = mavlink.MAV_LANDED_STATE_ON_GROUND
        self.seq = 0
        self.mission_state = mavlink.MISSION_STATE_NO_MISSION
        self.flying_since: float | None = None
        self.requests_sent = 0
        self.received: list[str] = []
        self.commands: list[object] = []
        self.intervals: dict[int, float] = {}
        self.error: BaseException | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> FakeAutopilot:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self.sock.close()
        if self.error is not None:
            raise self.error

    def _lost(self, msg: object) -> bool:
        """Loss decisions for protocol messages come from their own seeded stream, so that the
        periodic messages (whose number depends on timing) do not shift them."""
        rng = self.rng if msg.get_type().startswith(("MISSION", "COMMAND")) else self.rng_periodic
        return rng.random() < self.cfg.loss

    def send(self, msg: object) -> None:
        if not self._lost(msg):
            self.sock.sendto(msg.pack(self.mav), self.peer)

    def _run(self) -> None:
        try:
            self._loop()
        except BaseException as exc:  # surfaced by __exit__, so a broken fake fails its test
            self.error = exc

    def _loop(self) -> None:
        next_hb = 0.0
        while not self._stop.is_set():
            ready, _, _ = select.select([self.sock], [], [], 0.01)
            if ready:
                data, addr = self.sock.recvfrom(65535)
                self.peer = addr  # answer whoever last talked
                for msg in self.mav.parse_buffer(data) or []:
                    if not self._lost(msg):
                        self._handle(msg)
            now = time.monotonic()
            if now >= next_hb:
                next_hb = now + 0.05
                self._heartbeat()
            if self.incoming is not None and now >= self.rerequest_at and not self.cfg.silent:
                self._request(len(self.incoming))
            self._fly(now)

    def _heartbeat(self) -> None:
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        self.send(mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_OCTOROTOR, mavlink.MAV_AUTOPILOT_GENERIC, base,
                                                    self.custom_mode, mavlink.MAV_STATE_ACTIVE, 3))
        self.send(mavlink.MAVLink_extended_sys_state_message(0, self.landed))
        prearm = mavlink.MAV_SYS_STATUS_PREARM_CHECK  # the pre-arm checks pass: armable
        health = prearm if self.cfg.armable else 0
        self.send(mavlink.MAVLink_sys_status_message(prearm, prearm, health, 0, 0, -1, -1, 0, 0, 0, 0, 0, 0))
        self.send(mavlink.MAVLink_mission_current_message(self.seq, len(self.mission), self.mission_state, 0))

    def _request(self, seq: int) -> None:
        self.requests_sent += 1
        self.rerequest_at = time.monotonic() + REREQUEST_S
        target = (self.peer_sys, self.peer_comp)
        self.send(mavlink.MAVLink_mission_request_int_message(*target, seq, 0))

    def _ack(self, result: int) -> None:
        self.send(mavlink.MAVLink_mission_ack_message(self.peer_sys, self.peer_comp, result, 0))

    def _command_ack(self, command: int, result: int) -> None:
        self.send(mavlink.MAVLink_command_ack_message(command, result, 0, 0, self.peer_sys, self.peer_comp))

    def _statustext(self, severity: int, text: str) -> None:
        self.send(mavlink.MAVLink_statustext_message(severity, text.encode(), 0, 0))

    def _handle(self, msg: object) -> None:
        kind = msg.get_type()
        self.received.append(kind)
        self.peer_sys, self.peer_comp = msg.get_srcSystem(), msg.get_srcComponent()
        cfg = self.cfg
        if kind.startswith("MISSION") and cfg.silent:
            return
        if kind == "MISSION_COUNT":
            if cfg.count_result is not None:
                self._ack(cfg.count_result)
            elif msg.count == 0:
                self.mission = []
                self._ack(mavlink.MAV_MISSION_ACCEPTED)
            elif self.incoming is None or msg.count != self.count or self.acked_last:
                self.incoming, self.count, self.acked_last = [], msg.count, False
                self._request(self.count if cfg.request_beyond else 0)
        elif kind == "MISSION_ITEM_INT":
            if self.incoming is None:
                if self.acked_last and msg.seq == len(self.mission) - 1:
                    self._ack(mavlink.MAV_MISSION_ACCEPTED)  # our final ACK was lost: send it again
                return
            if msg.seq != len(self.incoming):
                return  # a repeat of an item we have: ignore it, as PX4 does
            if msg.seq in cfg.reject_item:
                self.incoming = None  # abandon, keep the previous mission
                self.rerequest_at = math.inf
                self._ack(cfg.reject_item[msg.seq])
                return
            self.incoming.append(ms.MissionItemInt.from_message(msg))
            if len(self.incoming) == self.count:
                self.mission, self.incoming, self.acked_last = self.incoming, None, True
                self.rerequest_at = math.inf
                self.mission_state = mavlink.MISSION_STATE_NOT_STARTED
                self._ack(mavlink.MAV_MISSION_ACCEPTED)
            else:
                self._request(len(self.incoming))
        elif kind == "MISSION_REQUEST_LIST":
            self.send(mavlink.MAVLink_mission_count_message(self.peer_sys, self.peer_comp, len(self.mission), 0))
        elif kind == "MISSION_REQUEST_INT":
            if msg.seq < len(self.mission):
                self.send(self.mission[msg.seq].to_message(self.peer_sys, self.peer_comp))
            else:
                self._ack(mavlink.MAV_MISSION_INVALID_SEQUENCE)
        elif kind == "MISSION_CLEAR_ALL":
            if cfg.clear_result == mavlink.MAV_MISSION_ACCEPTED:
                self.mission = []
            self._ack(cfg.clear_result)
        elif kind == "COMMAND_LONG":
            self.commands.append(msg)
            self._command(msg)

    def _command(self, msg: object) -> None:
        c = msg.command
        if self.cfg.ignore_commands > 0:
            self.cfg.ignore_commands -= 1
            return
        if c == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            cfg = self.cfg
            if msg.param1 == 1 and cfg.arm_result != mavlink.MAV_RESULT_ACCEPTED and cfg.arm_refusals != 0:
                if cfg.arm_refusals is not None:
                    cfg.arm_refusals -= 1
                if cfg.stale_text:
                    self._statustext(mavlink.MAV_SEVERITY_INFO, cfg.stale_text)
                if cfg.arm_reason and not cfg.reason_after_ack:
                    self._statustext(mavlink.MAV_SEVERITY_CRITICAL, cfg.arm_reason)
                self._command_ack(c, cfg.arm_result)
                if cfg.arm_reason and cfg.reason_after_ack:
                    self._statustext(mavlink.MAV_SEVERITY_CRITICAL, cfg.arm_reason)
                return
            self.armed = msg.param1 == 1
            self._command_ack(c, mavlink.MAV_RESULT_ACCEPTED)
        elif c in (mavlink.MAV_CMD_MISSION_START, mavlink.MAV_CMD_DO_SET_MODE):
            ok = self.armed and bool(self.mission) and self.cfg.start_result is None
            if ok and self.flying_since is None:
                self.custom_mode, self.seq = AUTO_MISSION, 0
                self.mission_state = mavlink.MISSION_STATE_ACTIVE
                self.landed = mavlink.MAV_LANDED_STATE_IN_AIR
                self.flying_since = time.monotonic()
            refused = self.cfg.start_result or mavlink.MAV_RESULT_DENIED
            self._command_ack(c, mavlink.MAV_RESULT_ACCEPTED if ok else refused)
        elif c == mavlink.MAV_CMD_NAV_LAND:
            if self.flying_since is None:
                self.landed = mavlink.MAV_LANDED_STATE_ON_GROUND  # lands at once
            self._command_ack(c, mavlink.MAV_RESULT_ACCEPTED)
        elif c == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            self.intervals[int(msg.param1)] = msg.param2
            self._command_ack(c, mavlink.MAV_RESULT_ACCEPTED)
        elif c == mavlink.MAV_CMD_REQUEST_MESSAGE and msg.param1 == 242:
            self._command_ack(c, mavlink.MAV_RESULT_ACCEPTED)
            self.send(mavlink.MAVLink_home_position_message(473977420, 85455940, 488000, 0, 0, 0,
                                                            [1, 0, 0, 0], 0, 0, 0, 0))
        else:
            self._command_ack(c, mavlink.MAV_RESULT_UNSUPPORTED)

    def _fly(self, now: float) -> None:
        if self.flying_since is None:
            return
        seq = int((now - self.flying_since) / self.cfg.item_time_s)
        if self.cfg.disarm_at_item is not None and seq >= self.cfg.disarm_at_item:
            self.armed, self.flying_since = False, None
            return
        while self.seq < min(seq, len(self.mission)):
            self.send(mavlink.MAVLink_mission_item_reached_message(self.seq))
            self.seq += 1
            if self.seq < len(self.mission):
                self.send(mavlink.MAVLink_mission_current_message(self.seq, len(self.mission),
                                                                  self.mission_state, 0))
        if self.seq >= len(self.mission):
            self.seq = len(self.mission) - 1
            self.mission_state = mavlink.MISSION_STATE_COMPLETE
            self.landed = mavlink.MAV_LANDED_STATE_ON_GROUND
            self.custom_mode = AUTO_LOITER
            self.flying_since = None


@pytest.fixture
def link() -> Iterator[tuple[vh.Vehicle, callable]]:
    """A Vehicle on a free port and a factory for the fake autopilot that talks to it."""
    vehicle = vh.Vehicle("udpin:127.0.0.1:0")
    fakes: list[FakeAutopilot] = []

    def start(cfg: FakeConfig | None = None, sysid: int = 1) -> FakeAutopilot:
        fake = FakeAutopilot(vehicle.local_address[1], cfg, sysid).__enter__()
        fakes.append(fake)
        vehicle.wait_heartbeat(5.0)
        return fake

    yield vehicle, start
    vehicle.close()
    for fake in fakes:
        fake.__exit__()


def waypoints(n: int) -> list[ms.MissionItemInt]:
    return [ms.MissionItemInt.from_values(16, 3, (0.0, 1.0, 0.0, math.nan), 47.39 + 1e-5 * i, 8.54, 10.0 + i)
            for i in range(n)]


def test_upload_download_clear_round_trip(link) -> None:
    vehicle, start = link
    fake = start()
    items = ms.circle_mission() + waypoints(3)
    vehicle.upload_mission(items)
    assert fake.mission == ms.numbered(items)
    assert [it.current for it in fake.mission] == [1, 0, 0, 0, 0]
    assert vehicle.download_mission() == ms.numbered(items)
    vehicle.clear_mission()
    assert fake.mission == [] and vehicle.download_mission() == []


def test_100_items_over_a_link_dropping_10_percent(link) -> None:
    vehicle, start = link
    fake = start(FakeConfig(loss=0.10, seed=7))
    items = waypoints(100)
    t0 = time.monotonic()
    upload = vehicle.upload_mission(items)
    upload_s = time.monotonic() - t0
    assert fake.mission == ms.numbered(items)
    assert upload.requests >= 100
    t0 = time.monotonic()
    # each item lost costs the download one timeout: 0.2 s instead of 0.5 here (the retries are the same code)
    download = vehicle.run(vh.MissionDownload(target_system=1, timeout_s=0.2))  # the fake is system 1
    assert isinstance(download, vh.MissionDownload) and download.items == ms.numbered(items)
    print(f"10 % loss: upload {upload_s:.2f} s ({upload.requests} requests), download {time.monotonic() - t0:.2f} s")


ERROR_RESULTS = [r for r in mavlink.enums["MAV_MISSION_RESULT"] if 0 < r < mavlink.MAV_MISSION_RESULT_ENUM_END]


@pytest.mark.parametrize("result", ERROR_RESULTS)
def test_every_mission_result_surfaces_and_the_old_mission_stays(link, result: int) -> None:
    vehicle, start = link
    fake = start()
    old = ms.step_mission()
    vehicle.upload_mission(old)
    fake.cfg.reject_item = {1: result}
    with pytest.raises(tr.MissionTransferError) as err:
        vehicle.upload_mission(waypoints(3))
    name = mavlink.enums["MAV_MISSION_RESULT"][result].name
    assert err.value.result == result and err.value.result_name == name
    assert f"refused at item 1 (NAV_WAYPOINT): {name}" in str(err.value)
    assert vehicle.download_mission() == ms.numbered(old)


def test_no_space_at_count_and_refused_clear(link) -> None:
    vehicle, start = link
    fake = start(FakeConfig(count_result=mavlink.MAV_MISSION_NO_SPACE, clear_result=mavlink.MAV_MISSION_DENIED))
    with pytest.raises(tr.MissionTransferError, match=r"upload refused: MAV_MISSION_NO_SPACE"):
        vehicle.upload_mission(waypoints(2))
    with pytest.raises(tr.MissionTransferError, match="clear refused: MAV_MISSION_DENIED"):
        vehicle.clear_mission()
    assert fake.mission == []


def test_a_request_past_the_end_is_a_protocol_error(link) -> None:
    vehicle, start = link
    start(FakeConfig(request_beyond=True))
    with pytest.raises(tr.MissionProtocolError, match="asked for item 2 of a 2-item mission"):
        vehicle.upload_mission(waypoints(2))


def test_a_silent_vehicle_is_a_timeout_in_bounded_time(link) -> None:
    vehicle, start = link
    fake = start(FakeConfig(silent=True))
    t0 = time.monotonic()
    with pytest.raises(tr.VehicleTimeout, match="MISSION_REQUEST_INT after MISSION_COUNT 2 did not come after 6 tries"):
        vehicle.upload_mission(waypoints(2))
    nominal = (vh.TRANSFER_RETRIES + 1) * vh.TRANSFER_TIMEOUT_S  # every try waited for
    assert time.monotonic() - t0 < 2 * nominal  # bounded (a busy machine stretches it, not doubles it)
    assert fake.received.count("MISSION_COUNT") == 6  # the first try and 5 resends


def test_commands_ack_and_refusals_carry_the_reason(link) -> None:
    vehicle, start = link
    fake = start(FakeConfig(arm_result=mavlink.MAV_RESULT_DENIED, arm_reason="Preflight Fail: no GPS"))
    with pytest.raises(tr.CommandError, match="COMPONENT_ARM_DISARM refused: MAV_RESULT_DENIED; vehicle says: "
                                              "Preflight Fail: no GPS"):
        vehicle.arm()
    fake.cfg.arm_result = mavlink.MAV_RESULT_ACCEPTED
    vehicle.arm()
    vehicle.wait_armed(True, 2.0)
    with pytest.raises(tr.CommandError, match="MAV_RESULT_UNSUPPORTED"):
        vehicle.command(mavlink.MAV_CMD_DO_SET_ROI_LOCATION)
    vehicle.land()
    vehicle.disarm()
    vehicle.wait_armed(False, 2.0)


def test_a_refusal_reports_its_own_statustext_not_one_that_arrived_meanwhile(link) -> None:
    vehicle, start = link
    start(FakeConfig(arm_result=mavlink.MAV_RESULT_DENIED, arm_reason="Arming denied: no fresh state",
                     reason_after_ack=True, stale_text="Mission accepted: 2 items"))
    with pytest.raises(tr.CommandError) as err:
        vehicle.arm()
    assert err.value.reason == "Arming denied: no fresh state"
    assert str(err.value).endswith("vehicle says: Arming denied: no fresh state")


def test_refusal_reason_picks_the_commands_own_text_within_the_window() -> None:
    warn, crit, info = mavlink.MAV_SEVERITY_WARNING, mavlink.MAV_SEVERITY_CRITICAL, mavlink.MAV_SEVERITY_INFO
    arming = ("Arming denied", "Disarming denied")
    texts = [(0.5, crit, "Arming denied: not landed"),  # before the send: another command's
             (1.01, info, "Mission accepted: 2 items"),  # arrived late, says nothing about this command
             (1.02, crit, "Failsafe: something"),
             (1.03, crit, "Arming denied: no fresh state"),
             (9.0, crit, "Arming denied: later")]  # after the window
    assert tr.refusal_reason(texts, 1.0, 1.5, arming) == "Arming denied: no fresh state"
    assert tr.refusal_reason(texts, 1.0, 1.5) == "Arming denied: no fresh state"  # the latest serious one
    assert tr.refusal_reason(texts[:3], 1.0, 1.5, arming) == "Failsafe: something"  # no own words: serious
    assert tr.refusal_reason(texts[:2], 1.0, 1.5, arming) == ""  # INFO explains no refusal
    assert tr.refusal_reason([(1.1, warn, "Takeoff denied: disarmed")], 1.0, 1.5) == "Takeoff denied: disarmed"


def test_commands_are_resent_until_acked(link) -> None:
    vehicle, start = link
    fake = start(FakeConfig(ignore_commands=3))
    vehicle.arm()
    confirmations = [m.confirmation for m in fake.commands]
    assert confirmations == [0, 1, 2, 3] and fake.armed
    fake.cfg.ignore_commands = 5  # more than the retries
    t0 = time.monotonic()
    with pytest.raises(tr.VehicleTimeout, match="command COMPONENT_ARM_DISARM: COMMAND_ACK did not come after 5 tries"):
        vehicle.disarm()
    assert time.monotonic() - t0 < 2 * (vh.COMMAND_RETRIES + 1) * vh.COMMAND_TIMEOUT_S  # bounded: twice the tries' own


def test_stream_rates_are_asked_with_set_message_interval(link) -> None:
    vehicle, start = link
    fake = start()
    vehicle.set_message_interval(mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 50.0)
    vehicle.set_message_interval(mavlink.MAVLINK_MSG_ID_ATTITUDE, 0.0)
    vehicle.set_message_interval(mavlink.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS, -1.0)
    assert fake.intervals == {32: 20000.0, 30: 0.0, 375: -1.0}  # µs; 0 = default, -1 = stop


def test_commands_over_a_link_dropping_10_percent(link) -> None:
    vehicle, start = link
    fake = start(FakeConfig(loss=0.10, seed=5))
    for _ in range(5):
        vehicle.arm()
        vehicle.disarm()
    assert not fake.armed


def test_wait_heartbeat_is_bounded_and_ignores_ground_stations() -> None:
    with vh.Vehicle("udpin:127.0.0.1:0", heartbeat=False) as vehicle:
        gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=1)
        gcs.sendto(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(mav), vehicle.local_address)
        gcs.close()
        t0 = time.monotonic()
        with pytest.raises(tr.VehicleTimeout, match="no HEARTBEAT from an autopilot"):
            vehicle.wait_heartbeat(0.3)
        assert time.monotonic() - t0 < 1.0


def test_a_udp_port_in_use_is_refused_clearly() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        port = taken.getsockname()[1]
        with pytest.raises(connection.LinkError, match=f"UDP port {port} is already in use"):
            vh.Vehicle(f"udpin:127.0.0.1:{port}")


def test_with_instance_adds_to_the_port() -> None:
    assert connection.with_instance("udpin:127.0.0.1:14540", 2) == "udpin:127.0.0.1:14542"
    assert connection.with_instance("tcp:localhost:5760", 0) == "tcp:localhost:5760"
    with pytest.raises(ValueError):
        connection.with_instance("/dev/ttyUSB0", 1)
    assert connection.with_instance("/dev/ttyUSB0:921600", 0) == "/dev/ttyUSB0:921600"  # a baud rate, not a port
    for connect, instance in (("udpin:127.0.0.1:99999", 0), ("udpout:127.0.0.1:70000", 0),
                              ("udpin:127.0.0.1:65000", 999)):
        with pytest.raises(ValueError, match="outside 0-65535"):
            connection.with_instance(connect, instance)
    with pytest.raises(connection.LinkError, match="outside 0-65535"):
        connection.open_mavlink("udpin:127.0.0.1:99999")  # it raised OverflowError from bind()


IMPORT_AND_OPEN = """
import os, socket, sys
import gcs_tools.gcs_cli
print("MAVLINK20" in os.environ, "MAVLINK_DIALECT" in os.environ, "pymavlink.mavutil" in sys.modules)
from gcs_tools.connection import open_mavlink
from pymavlink.dialects.v20 import common as mavlink
probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
probe.bind(("127.0.0.1", 0))
conn = open_mavlink(f"udpout:127.0.0.1:{probe.getsockname()[1]}")
conn.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE)
print(hex(probe.recv(300)[0]), "MAVLINK20" in os.environ)
"""


def test_importing_the_client_changes_nothing_and_its_link_speaks_mavlink_2() -> None:
    """No os.environ switch and no pymavlink dialect chosen at import; the opened link frames
    MAVLink 2 (magic 0xfd) all the same, in a fresh interpreter without MAVLINK20."""
    env = {k: v for k, v in os.environ.items() if k not in ("MAVLINK20", "MAVLINK_DIALECT")}
    out = subprocess.run([sys.executable, "-c", IMPORT_AND_OPEN], env=env, capture_output=True, text=True,
                         timeout=60, check=True).stdout.split("\n")
    assert out[:2] == ["False False False", "0xfd False"], out


# --- the state machines without sockets ---------------------------------------------------

def _request(seq: int) -> object:
    return mavlink.MAVLink_mission_request_int_message(245, 190, seq, 0)


def _ack(result: int = 0) -> object:
    return mavlink.MAVLink_mission_ack_message(245, 190, result, 0)


def test_upload_state_machine_resends_count_then_last_item_and_ignores_a_stale_ack() -> None:
    up = tr.MissionUpload(waypoints(2), target_system=1, timeout_s=0.5, retries=2)
    assert [m.get_type() for m in up.start(0.0)] == ["MISSION_COUNT"]
    assert up.handle(_ack(), 0.1) == [] and not up.done  # a late ACK of an earlier upload
    assert up.poll(0.4) == []
    assert [m.get_type() for m in up.poll(0.5)] == ["MISSION_COUNT"]
    assert [(m.get_type(), m.seq) for m in up.handle(_request(0), 0.6)] == [("MISSION_ITEM_INT", 0)]
    assert [(m.get_type(), m.seq) for m in up.handle(_request(1), 0.7)] == [("MISSION_ITEM_INT", 1)]
    assert [(m.get_type(), m.seq) for m in up.poll(1.2)] == [("MISSION_ITEM_INT", 1)]  # the ACK was lost?
    assert up.poll(1.7) and not up.poll(1.8)
    with pytest.raises(tr.VehicleTimeout, match="MISSION_ACK after the last item did not come after 3 tries"):
        up.poll(2.2)


def test_upload_state_machine_refuses_an_early_accept() -> None:
    up = tr.MissionUpload(waypoints(3), target_system=1)
    up.start(0.0)
    up.handle(_request(0), 0.1)
    with pytest.raises(tr.MissionProtocolError, match="ACCEPTED after 1 of 3 items"):
        up.handle(_ack(), 0.2)


def test_download_state_machine_re_requests_and_acks() -> None:
    down = tr.MissionDownload(target_system=1, timeout_s=0.5, retries=1)
    assert [m.get_type() for m in down.start(0.0)] == ["MISSION_REQUEST_LIST"]
    out = down.handle(mavlink.MAVLink_mission_count_message(245, 190, 2, 0), 0.1)
    assert [(m.get_type(), m.seq) for m in out] == [("MISSION_REQUEST_INT", 0)]
    assert [(m.get_type(), m.seq) for m in down.poll(0.6)] == [("MISSION_REQUEST_INT", 0)]
    item = waypoints(2)[1]
    assert down.handle(item.replace(seq=1).to_message(245, 190), 0.7) == []  # out of order: ignored
    down.handle(item.replace(seq=0).to_message(245, 190), 0.8)
    out = down.handle(item.replace(seq=1).to_message(245, 190), 0.9)
    assert [(m.get_type(), m.type) for m in out] == [("MISSION_ACK", 0)] and down.done
    assert down.items == [item.replace(seq=0), item.replace(seq=1)]


def test_command_state_machine_waits_while_in_progress() -> None:
    cmd = tr.CommandTransfer(400, [1], target_system=1, timeout_s=0.5, retries=1)
    assert cmd.start(0.0)[0].confirmation == 0
    assert cmd.poll(0.5)[0].confirmation == 1
    ack = mavlink.MAVLink_command_ack_message(400, mavlink.MAV_RESULT_IN_PROGRESS, 50, 0, 245, 190)
    assert cmd.handle(ack, 0.6) == [] and cmd.poll(5.0) == []  # no resend while in progress
    done = mavlink.MAVLink_command_ack_message(400, mavlink.MAV_RESULT_ACCEPTED, 100, 0, 245, 190)
    cmd.handle(done, 6.0)
    assert cmd.done and cmd.result == 0


# --- octo-gcs against the fake --------------------------------------------------------------

@pytest.fixture
def fake_for_cli() -> Iterator[tuple[int, callable]]:
    port = free_port(socket.SOCK_DGRAM)
    fakes: list[FakeAutopilot] = []

    def start(cfg: FakeConfig | None = None) -> FakeAutopilot:
        fake = FakeAutopilot(port, cfg).__enter__()
        fakes.append(fake)
        return fake

    yield port, start
    for fake in fakes:
        fake.__exit__()


def _cli(port: int, *argv: str) -> int:
    return gcs_cli.main([*argv, "--connect", f"udpin:127.0.0.1:{port}", "--heartbeat-timeout", "5"])


def test_octo_gcs_upload_download_clear(fake_for_cli, tmp_path, capsys) -> None:
    port, start = fake_for_cli
    fake = start()
    path = mf.write_wpl(tmp_path / "step.waypoints", ms.step_mission())
    assert _cli(port, "upload", str(path)) == 0
    assert fake.mission == ms.step_mission()
    out = tmp_path / "down.waypoints"
    assert _cli(port, "download", "--out", str(out)) == 0
    downloaded = mf.read_wpl(out)
    assert downloaded.items == ms.step_mission() and downloaded.home == DEFAULT_HOME
    assert "OCTO_STEP" in capsys.readouterr().out
    assert _cli(port, "clear") == 0 and fake.mission == []
    bad = tmp_path / "bad.txt"
    bad.write_text("QGC WPL 110\n1\t0\n")
    assert _cli(port, "upload", str(bad)) == 2
    assert "bad.txt:2: expected 12 fields" in capsys.readouterr().err


@pytest.mark.parametrize("mission", ["circle", "step"])
def test_octo_gcs_fly_completes_a_paper_mission(fake_for_cli, mission, capsys) -> None:
    port, start = fake_for_cli
    fake = start()
    assert _cli(port, "fly", mission, "--timeout", "20") == 0
    out = capsys.readouterr()
    assert "mission of 2 items completed" in out.out
    assert "reached item 2/2" in out.err and "landed and disarmed" in out.err
    expected = ms.circle_mission() if mission == "circle" else ms.step_mission()
    assert fake.mission == expected and not fake.armed
    assert fake.received.count("MISSION_COUNT") >= 1 and "HEARTBEAT" in fake.received


def test_octo_gcs_fly_fails_when_the_vehicle_disarms_midway(fake_for_cli, capsys) -> None:
    port, start = fake_for_cli
    start(FakeConfig(disarm_at_item=1, item_time_s=0.3))
    assert _cli(port, "fly", "circle", "--timeout", "20") == 1
    err = capsys.readouterr().err
    assert "disarmed before the mission completed" in err and "commanded NAV_LAND" in err


def test_octo_gcs_fly_disarms_a_vehicle_still_on_the_ground_when_the_start_is_refused(fake_for_cli,
                                                                                      capsys) -> None:
    port, start = fake_for_cli
    fake = start(FakeConfig(start_result=mavlink.MAV_RESULT_DENIED))
    assert _cli(port, "fly", "circle", "--timeout", "20") == 1
    err = capsys.readouterr().err
    assert "disarmed (still on the ground)" in err and "commanded NAV_LAND" not in err
    assert not fake.armed  # not left armed on the ground (it was: NAV_LAND on the ground kept it armed)


def test_octo_gcs_fly_refuses_an_empty_mission_file_before_touching_the_vehicle(fake_for_cli, tmp_path,
                                                                                 capsys) -> None:
    port, start = fake_for_cli
    fake = start()
    empty = tmp_path / "empty.waypoints"
    empty.write_text("QGC WPL 110\n")
    assert _cli(port, "fly", str(empty)) == 2
    assert "no mission items to fly" in capsys.readouterr().err
    assert "MISSION_COUNT" not in fake.received and "COMMAND_LONG" not in fake.received


def test_octo_gcs_fly_times_out_and_lands(fake_for_cli, capsys) -> None:
    port, start = fake_for_cli
    start(FakeConfig(item_time_s=30.0))
    t0 = time.monotonic()
    assert _cli(port, "fly", "step", "--timeout", "1.5") == 1
    assert time.monotonic() - t0 < 6.0
    err = capsys.readouterr().err
    assert "not within" in err and "commanded NAV_LAND" in err


def test_octo_gcs_fly_refuses_arming_with_the_reason(fake_for_cli, capsys) -> None:
    port, start = fake_for_cli
    start(FakeConfig(arm_result=mavlink.MAV_RESULT_TEMPORARILY_REJECTED, arm_reason="not ready"))
    assert _cli(port, "fly", "step") == 1
    assert "MAV_RESULT_TEMPORARILY_REJECTED; vehicle says: not ready" in capsys.readouterr().err


def test_octo_gcs_fly_refuses_mission_options_with_a_file(tmp_path, capsys) -> None:
    path = mf.write_wpl(tmp_path / "m.txt", ms.step_mission())
    assert gcs_cli.main(["fly", str(path), "--radius", "1"]) == 2
    assert "--radius applies to the step and circle missions" in capsys.readouterr().err
    assert gcs_cli.main(["fly", "step", "--radius", "1"]) == 2
    assert "--radius does not apply to the step mission" in capsys.readouterr().err


def test_octo_gcs_without_vehicle_fails_in_bounded_time(capsys) -> None:
    port = free_port(socket.SOCK_DGRAM)
    t0 = time.monotonic()
    assert gcs_cli.main(["clear", "--connect", f"udpin:127.0.0.1:{port}", "--heartbeat-timeout", "0.3"]) == 1
    assert time.monotonic() - t0 < 2.0
    assert "no HEARTBEAT from an autopilot" in capsys.readouterr().err


def test_a_vehicle_that_keeps_asking_for_the_same_item_is_given_up_on() -> None:
    up = tr.MissionUpload(waypoints(2), target_system=1, timeout_s=0.5, retries=2)
    up.start(0.0)
    for k in range(3):
        assert up.handle(_request(0), 0.1 * (k + 1))
    with pytest.raises(tr.VehicleTimeout, match="asked for item 0 3 times more"):
        up.handle(_request(0), 0.4)


def test_octo_gcs_fly_global_frame_uses_the_vehicles_home(fake_for_cli) -> None:
    port, start = fake_for_cli
    fake = start()
    assert _cli(port, "fly", "circle", "--frame", "global", "--turns", "1", "--timeout", "20") == 0
    circle = fake.mission[0]
    assert (circle.frame, circle.x, circle.y, circle.z, circle.param3) == (3, 473977420, 85455940, 5.0, 1.0)


def test_octo_gcs_fly_lands_a_mission_that_ends_in_the_air(fake_for_cli, tmp_path, capsys) -> None:
    port, start = fake_for_cli
    fake = start()
    path = mf.write_wpl(tmp_path / "hover.waypoints", waypoints(2))
    real_fly = fake._fly

    def fly_and_stay_up(now: float) -> None:  # the fake lands by itself only when told to
        real_fly(now)
        if fake.flying_since is None and fake.mission_state == mavlink.MISSION_STATE_COMPLETE and \
                mavlink.MAV_CMD_NAV_LAND not in [m.command for m in fake.commands]:
            fake.landed = mavlink.MAV_LANDED_STATE_IN_AIR
    fake._fly = fly_and_stay_up
    assert _cli(port, "fly", str(path), "--timeout", "20") == 0
    assert "commanded NAV_LAND (the mission ends in the air)" in capsys.readouterr().err
    assert [m.command for m in fake.commands].count(mavlink.MAV_CMD_NAV_LAND) >= 1


# --- arming in `octo-gcs fly`: transient refusals are retried ------------------------------

class ArmingVehicle:
    """Stands in for Vehicle in fly_command.arm_retrying: refusals to raise, then acceptance."""

    def __init__(self, *refusals: tr.CommandError) -> None:
        self.refusals = list(refusals)
        self.arms = 0
        self.waits: list[bool] = []  # the `fresh` of each wait_armable

    def wait_armable(self, timeout: float, fresh: bool = False) -> None:
        assert timeout > 0
        self.waits.append(fresh)

    def arm(self) -> None:
        self.arms += 1
        if self.refusals:
            raise self.refusals.pop(0)


def _denied(reason: str, result: int = mavlink.MAV_RESULT_DENIED) -> tr.CommandError:
    return tr.CommandError(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, result, reason)


def test_an_arm_refused_for_a_transient_reason_is_retried_once_armable_again() -> None:
    v = ArmingVehicle(_denied("Arming denied: no fresh state"), _denied("Arming denied: state invalid"))
    fly_command.arm_retrying(v, time.monotonic() + 60)
    assert v.arms == 3 and v.waits == [True, True]


def test_an_arm_refused_for_a_lasting_reason_is_not_retried() -> None:
    for reason in ("Arming denied: no fresh state, not landed", "Arming denied: mission invalid", "Preflight Fail"):
        v = ArmingVehicle(_denied(reason))
        with pytest.raises(tr.CommandError, match=reason):
            fly_command.arm_retrying(v, time.monotonic() + 60)
        assert v.arms == 1 and v.waits == []


def test_transient_arm_refusals_are_tried_a_bounded_number_of_times_and_the_reason_kept() -> None:
    v = ArmingVehicle(*[_denied("Arming denied: no fresh state")] * 10)
    with pytest.raises(tr.CommandError, match="vehicle says: Arming denied: no fresh state"):
        fly_command.arm_retrying(v, time.monotonic() + 60)
    assert v.arms == fly_command.ARM_TRIES
    v = ArmingVehicle(*[_denied("", mavlink.MAV_RESULT_TEMPORARILY_REJECTED)] * 10)
    with pytest.raises(tr.CommandError, match="TEMPORARILY_REJECTED"):
        fly_command.arm_retrying(v, time.monotonic() + 60)
    assert v.arms == fly_command.ARM_TRIES
    v = ArmingVehicle(*[_denied("Arming denied: no fresh state")] * 10)
    with pytest.raises(tr.CommandError):
        fly_command.arm_retrying(v, time.monotonic() - 1)  # no time left: no retry
    assert v.arms == 1


def test_octo_gcs_fly_retries_an_arm_refused_while_the_state_is_not_fresh(fake_for_cli, capsys) -> None:
    port, start = fake_for_cli
    fake = start(FakeConfig(arm_result=mavlink.MAV_RESULT_DENIED, arm_refusals=1, reason_after_ack=True,
                            arm_reason="Arming denied: no fresh state", stale_text="Mission accepted: 2 items"))
    assert _cli(port, "fly", "step", "--timeout", "20") == 0
    err = capsys.readouterr().err
    assert "arming refused (Arming denied: no fresh state): try 2/4 once armable" in err
    assert [m.param1 for m in fake.commands if m.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM][:2] == [1, 1]


def test_octo_gcs_arm_retries_a_transient_refusal_and_reports_a_lasting_one(fake_for_cli, capsys) -> None:
    port, start = fake_for_cli
    fake = start(FakeConfig(arm_result=mavlink.MAV_RESULT_DENIED, arm_refusals=1, reason_after_ack=True,
                            arm_reason="Arming denied: no fresh state"))
    assert _cli(port, "arm") == 0 and fake.armed
    out = capsys.readouterr()
    assert out.out == "armed\n" and "arming refused (Arming denied: no fresh state): try 2/4" in out.err
    assert "HEARTBEAT" not in fake.received  # a one-shot verb is no ground station staying connected
    fake.armed, fake.cfg.arm_refusals, fake.cfg.arm_reason = False, None, "Arming denied: not landed"
    assert _cli(port, "arm") == 1
    assert "failed: COMPONENT_ARM_DISARM refused: MAV_RESULT_DENIED; vehicle says: Arming denied: not landed" \
        in capsys.readouterr().err


def test_octo_gcs_disarm_force_sends_the_force_magic(fake_for_cli, capsys) -> None:
    port, start = fake_for_cli
    fake = start()
    assert _cli(port, "disarm") == 0 and _cli(port, "disarm", "--force") == 0
    assert capsys.readouterr().out == "disarmed\ndisarmed (forced)\n"
    disarms = [m for m in fake.commands if m.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM]
    assert [(m.param1, m.param2) for m in disarms] == [(0, 0), (0, ARM_FORCE_MAGIC)]


VERBS = [["arm"], ["disarm"], ["takeoff"], ["land"], ["rtl"], ["hold"], ["mode"], ["param", "get"], ["param", "set"],
         ["param", "list"], ["param", "save"], ["param", "load"]]


def _subparser(parser: object, names: list[str]) -> object:
    for name in names:
        parser = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction").choices[name]
    return parser


@pytest.mark.parametrize("argv", VERBS)
def test_every_verb_option_states_its_default(argv: list[str]) -> None:
    parser = _subparser(gcs_cli.build_parser(), argv)
    options = [a for a in parser._actions if a.option_strings and a.dest != "help"]
    assert any(a.dest == "connect" for a in options)
    assert [a.option_strings[0] for a in options if "default" not in (a.help or "")] == []


def test_mode_names_are_px4s_and_a_wrong_one_is_refused_before_the_vehicle(capsys) -> None:
    assert ground_verbs.PX4_MODES["AUTO.LOITER"] == (4, 3) and ground_verbs.PX4_MODES["POSCTL"] == (3, 0)
    assert ground_verbs.PX4_MODES["AUTO.MISSION"] == (4, 4) and ground_verbs.PX4_MODES["OFFBOARD"] == (6, 0)
    with pytest.raises(SystemExit) as exit_:
        gcs_cli.main(["mode", "loiter"])
    assert exit_.value.code == 2 and "unknown mode 'loiter'; choose from MANUAL" in capsys.readouterr().err


def test_a_malformed_parameter_file_is_refused_before_the_vehicle(fake_for_cli, tmp_path, capsys) -> None:
    port, start = fake_for_cli
    fake = start()
    bad = tmp_path / "bad.parm"
    bad.write_text("MIS_SPEED 1\nMIS_CLIMB_SPD\n")
    assert _cli(port, "param", "load", str(bad)) == 2
    assert f"{bad}:2: 1 field, but this is a mavproxy file" in capsys.readouterr().err
    assert fake.received == []


def test_octo_gcs_fly_arms_a_vehicle_never_armable_anyway_and_reports_its_reason(fake_for_cli, capsys,
                                                                                monkeypatch) -> None:
    monkeypatch.setattr(fly_command, "ARMABLE_TIMEOUT_S", 0.5)
    port, start = fake_for_cli
    start(FakeConfig(armable=False, arm_result=mavlink.MAV_RESULT_DENIED, arm_reason="Arming denied: not landed",
                     reason_after_ack=True))
    assert _cli(port, "fly", "step", "--timeout", "20") == 1
    err = capsys.readouterr().err
    assert "armable (SYS_STATUS pre-arm checks passed): not within 0.5 s: arming anyway" in err
    assert "failed: COMPONENT_ARM_DISARM refused: MAV_RESULT_DENIED; vehicle says: Arming denied: not landed" in err
