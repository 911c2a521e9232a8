"""A pymavlink ground client for the autopilot: connect, missions, commands, parameters, progress.

The protocol state machines (`MissionUpload`, `MissionDownload`, `MissionClear`,
`CommandTransfer`, `ParamList`, `ParamRead`, `ParamSet`) take messages and the time and return
the messages to send; they own no socket, so tests drive them directly. `Vehicle` wires them
to a pymavlink connection, sends the ground station's HEARTBEAT at 1 Hz (unless told not to),
and bounds every wait with a timeout.

Mission transfers follow the MAVLink mission protocol as MAVSDK does it: MISSION_COUNT ->
MISSION_REQUEST_INT per item -> MISSION_ITEM_INT -> MISSION_ACK, 0.5 s timeouts, 5 retries
per step (the count is resent; once items flow the vehicle re-requests what it missed, and a
repeat of the last item sent asks a vehicle whose final MISSION_ACK was lost for it again).
Every MAV_MISSION_RESULT and MAV_RESULT other than success raises an exception that names it,
with the vehicle's STATUSTEXT that explains a refusal (`refusal_reason`). Parameters: the list
by PARAM_REQUEST_LIST with the missing indices read by index, reads by name, sets confirmed by
an exact PARAM_VALUE echo (another value is a refusal).
"""
from __future__ import annotations

import errno
import math
import os
import socket
import time
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

os.environ.setdefault("MAVLINK20", "1")  # pymavlink's switch for MAVLink 2 framing, read at import
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

if mavutil.mavlink.WIRE_PROTOCOL_VERSION != "2.0":  # mavutil was imported before MAVLINK20 was set
    mavutil.set_dialect("common")

from gcs_tools.missions import MissionItem, command_name, numbered  # noqa: E402
from gcs_tools.param_files import float32, value_text  # noqa: E402
from gcs_tools.telemetry_schema import PX4_MAIN_AUTO, PX4_SUB_MISSION, enum_name, mode_name  # noqa: E402
from octo_core.ports import API_REMOTE_PORT  # noqa: E402

DEFAULT_CONNECT = f"udpin:127.0.0.1:{API_REMOTE_PORT}"  # the autopilot's API endpoint (PX4 SITL style)
SCRIPT_SYSTEM_ID = 245  # MAVSDK's id for a ground script; ground stations use 255
GCS_COMPONENT_ID = mavlink.MAV_COMP_ID_MISSIONPLANNER  # 190
AUTOPILOT_COMPONENT_ID = mavlink.MAV_COMP_ID_AUTOPILOT1  # 1
TRANSFER_TIMEOUT_S = 0.5
TRANSFER_RETRIES = 5
COMMAND_TIMEOUT_S = 0.5
COMMAND_RETRIES = 4  # MAVSDK/MAVProxy resend a command 4 times, 0.5 s apart
COMMAND_IN_PROGRESS_TIMEOUT_S = 10.0
HEARTBEAT_PERIOD_S = 1.0
DISARM_GRACE_S = 2.0  # a vehicle that disarms on touchdown may report the last item just after
ARM_MAGIC_FORCE = 21196
PARAM_TIMEOUT_S = 0.5
PARAM_RETRIES = 4
PARAM_LIST_TIMEOUT_S = 1.0  # no new PARAM_VALUE of a list this long: ask for the missing ones
PARAM_READ_BATCH = 10  # missing indices asked for per timeout
REASON_GRACE_S = 0.3  # after a refusal, wait this long for the STATUSTEXT that says why
REFUSAL_PREFIXES = {mavlink.MAV_CMD_COMPONENT_ARM_DISARM: ("Arming denied", "Disarming denied")}  # PX4's words
MISSION = mavlink.MAV_MISSION_TYPE_MISSION
Message = Any


class VehicleError(Exception):
    """Base class of the client's errors; str() is one line for people."""


class VehicleTimeout(VehicleError):
    """A bounded wait ran out."""


class LinkError(VehicleError):
    """The MAVLink connection could not be opened."""


class MissionTransferError(VehicleError):
    """The vehicle answered a mission transfer with a MAV_MISSION_RESULT other than ACCEPTED."""

    def __init__(self, operation: str, result: int, where: str = "") -> None:
        self.operation = operation
        self.result = result
        self.result_name = enum_name("MAV_MISSION_RESULT", result)
        entry = mavlink.enums["MAV_MISSION_RESULT"].get(result)
        description = entry.description.rstrip(".") if entry is not None and entry.description else "unknown result"
        super().__init__(f"mission {operation} refused{where}: {self.result_name} ({description})")


class MissionProtocolError(VehicleError):
    """The vehicle broke the mission protocol (asked for an item that does not exist, acked early)."""


class ParamRefused(VehicleError):
    """PARAM_SET answered with the old value; carries the vehicle's STATUSTEXT reason."""

    def __init__(self, name: str, asked: float, kept: float, reason: str = "") -> None:
        self.name, self.asked, self.kept, self.reason = name, asked, kept, reason
        text = f"{name} {value_text(asked)} refused: the vehicle kept {value_text(kept)}"
        super().__init__(text + (f"; vehicle says: {reason}" if reason else ""))


class CommandError(VehicleError):
    """A COMMAND_ACK with a MAV_RESULT other than ACCEPTED; carries the vehicle's STATUSTEXT reason."""

    def __init__(self, command: int, result: int, reason: str = "") -> None:
        self.command = command
        self.result = result
        self.result_name = enum_name("MAV_RESULT", result)
        self.reason = reason
        text = f"{command_name(command)} refused: {self.result_name}"
        super().__init__(text + (f"; vehicle says: {reason}" if reason else ""))


# --- Protocol state machines (no I/O) -------------------------------------------------------

class Transfer:
    """A request/response exchange with per-step timeouts and retries.

    start(now) and handle(msg, now) return the messages to send; poll(now) returns what to
    resend after a timeout and raises VehicleTimeout once the retries of a step are used up.
    """

    operation = "transfer"

    def __init__(self, target_system: int, target_component: int, timeout_s: float, retries: int) -> None:
        self.target_system = target_system
        self.target_component = target_component
        self.timeout_s = timeout_s
        self.retries = retries
        self.done = False
        self.deadline = math.inf
        self._retries_left = retries

    def start(self, now: float) -> list[Message]:
        self._progress(now)
        return self._first()

    def poll(self, now: float) -> list[Message]:
        if self.done or now < self.deadline:
            return []
        if self._retries_left <= 0:
            raise VehicleTimeout(f"{self.operation}: {self._waiting_for()} did not come after "
                                 f"{self.retries + 1} tries {self.timeout_s:g} s apart")
        self._retries_left -= 1
        self.deadline = now + self.timeout_s
        return self._resend()

    def handle(self, msg: Message, now: float) -> list[Message]:
        raise NotImplementedError

    def _progress(self, now: float) -> None:
        """The exchange moved on: a fresh timeout and a full set of retries."""
        self._retries_left = self.retries
        self.deadline = now + self.timeout_s

    def _finish(self) -> None:
        self.done = True
        self.deadline = math.inf

    def _first(self) -> list[Message]:
        raise NotImplementedError

    def _resend(self) -> list[Message]:
        raise NotImplementedError

    def _waiting_for(self) -> str:
        raise NotImplementedError


def _is_mission(msg: Message) -> bool:
    return getattr(msg, "mission_type", MISSION) == MISSION


class MissionUpload(Transfer):
    """Upload: MISSION_COUNT, then one MISSION_ITEM_INT per request, until MISSION_ACK."""

    operation = "mission upload"

    def __init__(self, items: Sequence[MissionItem], target_system: int, target_component: int = AUTOPILOT_COMPONENT_ID,
                 timeout_s: float = TRANSFER_TIMEOUT_S, retries: int = TRANSFER_RETRIES,
                 progress: Callable[[int, int], None] | None = None) -> None:
        super().__init__(target_system, target_component, timeout_s, retries)
        self.items = numbered(items)
        self.progress = progress
        self.requested: set[int] = set()
        self.last_sent: int | None = None
        self.requests = 0

    def _count(self) -> Message:
        return mavlink.MAVLink_mission_count_message(self.target_system, self.target_component,
                                                     len(self.items), MISSION)

    def _item(self, seq: int) -> Message:
        return self.items[seq].to_message(self.target_system, self.target_component)

    def _first(self) -> list[Message]:
        return [self._count()]

    def _resend(self) -> list[Message]:
        return [self._count()] if self.last_sent is None else [self._item(self.last_sent)]

    def _waiting_for(self) -> str:
        if self.last_sent is None:
            return f"the first MISSION_REQUEST_INT after MISSION_COUNT {len(self.items)}"
        if self.last_sent == len(self.items) - 1:
            return "MISSION_ACK after the last item"
        return f"MISSION_REQUEST_INT for item {self.last_sent + 1}"

    def handle(self, msg: Message, now: float) -> list[Message]:
        kind = msg.get_type()
        if self.done or not _is_mission(msg):
            return []
        if kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            seq = msg.seq
            if seq >= len(self.items):
                raise MissionProtocolError(f"{self.operation}: the vehicle asked for item {seq} of a "
                                           f"{len(self.items)}-item mission")
            self.requests += 1
            if seq in self.requested:  # asked again: our item was lost; that uses up one try
                if self._retries_left <= 0:
                    raise VehicleTimeout(f"{self.operation}: the vehicle asked for item {seq} "
                                         f"{self.retries + 1} times more without taking it")
                self._retries_left -= 1
                self.deadline = now + self.timeout_s
            else:
                self._progress(now)
            self.requested.add(seq)
            self.last_sent = seq
            if self.progress is not None:
                self.progress(len(self.requested), len(self.items))
            return [self._item(seq)]
        if kind == "MISSION_ACK":
            if msg.type == mavlink.MAV_MISSION_ACCEPTED and self.items and self.last_sent is None:
                return []  # a late ACK of an earlier transfer: a count is never accepted outright
            if msg.type != mavlink.MAV_MISSION_ACCEPTED:
                where = ("" if self.last_sent is None else
                         f" at item {self.last_sent} ({self.items[self.last_sent].name})")
                raise MissionTransferError("upload", msg.type, where)
            if self.items and self.last_sent != len(self.items) - 1:
                raise MissionProtocolError(f"{self.operation}: MISSION_ACK ACCEPTED after "
                                           f"{len(self.requested)} of {len(self.items)} items")
            self._finish()
        return []


class MissionDownload(Transfer):
    """Download: MISSION_REQUEST_LIST -> MISSION_COUNT, MISSION_REQUEST_INT per item, MISSION_ACK."""

    operation = "mission download"

    def __init__(self, target_system: int, target_component: int = AUTOPILOT_COMPONENT_ID,
                 timeout_s: float = TRANSFER_TIMEOUT_S, retries: int = TRANSFER_RETRIES) -> None:
        super().__init__(target_system, target_component, timeout_s, retries)
        self.count: int | None = None
        self.items: list[MissionItem] = []

    def _request(self) -> Message:
        if self.count is None:
            return mavlink.MAVLink_mission_request_list_message(self.target_system, self.target_component, MISSION)
        return mavlink.MAVLink_mission_request_int_message(self.target_system, self.target_component,
                                                           len(self.items), MISSION)

    def _ack(self) -> Message:
        return mavlink.MAVLink_mission_ack_message(self.target_system, self.target_component,
                                                   mavlink.MAV_MISSION_ACCEPTED, MISSION)

    def _first(self) -> list[Message]:
        return [self._request()]

    _resend = _first

    def _waiting_for(self) -> str:
        return "MISSION_COUNT" if self.count is None else f"MISSION_ITEM_INT {len(self.items)}"

    def handle(self, msg: Message, now: float) -> list[Message]:
        kind = msg.get_type()
        if self.done or not _is_mission(msg):
            return []
        if kind == "MISSION_COUNT" and self.count is None:
            self.count = msg.count
            self._progress(now)
            if self.count == 0:
                self._finish()
                return [self._ack()]
            return [self._request()]
        if kind in ("MISSION_ITEM_INT", "MISSION_ITEM") and self.count is not None and msg.seq == len(self.items):
            self.items.append(MissionItem.from_message(msg))
            self._progress(now)
            if len(self.items) == self.count:
                self._finish()
                return [self._ack()]
            return [self._request()]
        if kind == "MISSION_ACK" and msg.type != mavlink.MAV_MISSION_ACCEPTED:
            where = "" if self.count is None else f" at item {len(self.items)}"
            raise MissionTransferError("download", msg.type, where)
        return []


class MissionClear(Transfer):
    """MISSION_CLEAR_ALL -> MISSION_ACK."""

    operation = "mission clear"

    def _first(self) -> list[Message]:
        return [mavlink.MAVLink_mission_clear_all_message(self.target_system, self.target_component, MISSION)]

    _resend = _first

    def _waiting_for(self) -> str:
        return "MISSION_ACK"

    def handle(self, msg: Message, now: float) -> list[Message]:
        if self.done or msg.get_type() != "MISSION_ACK" or not _is_mission(msg):
            return []
        if msg.type != mavlink.MAV_MISSION_ACCEPTED:
            raise MissionTransferError("clear", msg.type)
        self._finish()
        return []


class CommandTransfer(Transfer):
    """COMMAND_LONG -> COMMAND_ACK for the same command; resent with confirmation + 1 on timeout.

    IN_PROGRESS keeps waiting (up to COMMAND_IN_PROGRESS_TIMEOUT_S without resending). A refusal
    raises CommandError without a reason: the STATUSTEXT explaining it may still be on its way
    (`Vehicle.command` waits for it, see `refusal_reason`).
    """

    def __init__(self, command: int, params: Sequence[float], target_system: int,
                 target_component: int = AUTOPILOT_COMPONENT_ID, timeout_s: float = COMMAND_TIMEOUT_S,
                 retries: int = COMMAND_RETRIES) -> None:
        super().__init__(target_system, target_component, timeout_s, retries)
        if len(params) > 7:
            raise ValueError(f"a command has at most 7 params, got {len(params)}")
        self.command = command
        self.params = [float(p) for p in params] + [0.0] * (7 - len(params))
        self.confirmation = 0
        self.operation = f"command {command_name(command)}"
        self.result: int | None = None

    def _send(self) -> list[Message]:
        return [mavlink.MAVLink_command_long_message(self.target_system, self.target_component, self.command,
                                                     self.confirmation, *self.params)]

    def _first(self) -> list[Message]:
        return self._send()

    def _resend(self) -> list[Message]:
        self.confirmation = min(self.confirmation + 1, 255)
        return self._send()

    def _waiting_for(self) -> str:
        return "COMMAND_ACK"

    def handle(self, msg: Message, now: float) -> list[Message]:
        if self.done or msg.get_type() != "COMMAND_ACK" or msg.command != self.command:
            return []
        if msg.result == mavlink.MAV_RESULT_IN_PROGRESS:
            self._retries_left = 0  # no resend while the vehicle works on it
            self.deadline = now + COMMAND_IN_PROGRESS_TIMEOUT_S
            return []
        self.result = msg.result
        self._finish()
        if msg.result != mavlink.MAV_RESULT_ACCEPTED:
            raise CommandError(self.command, msg.result)
        return []


@dataclass(frozen=True)
class Param:
    """A parameter as a PARAM_VALUE reports it."""

    name: str
    value: float
    type: int
    index: int
    count: int

    @classmethod
    def from_message(cls, msg: Message) -> Param:
        return cls(param_name(msg.param_id), msg.param_value, msg.param_type, msg.param_index, msg.param_count)


def param_name(param_id: str | bytes) -> str:
    """PARAM_*.param_id as text: up to 16 characters, NUL-terminated only when shorter."""
    if isinstance(param_id, bytes):
        param_id = param_id.decode("ascii", "replace")
    return param_id.split("\x00", 1)[0]


class ParamList(Transfer):
    """PARAM_REQUEST_LIST -> every PARAM_VALUE (param_index of param_count). When they stop coming
    (timeout_s without a new one), the indices still missing are asked for with PARAM_REQUEST_READ
    by index, PARAM_READ_BATCH at a time, as QGroundControl does; no first answer: the list is
    asked for again."""

    operation = "parameter list"

    def __init__(self, target_system: int, target_component: int = AUTOPILOT_COMPONENT_ID,
                 timeout_s: float = PARAM_LIST_TIMEOUT_S, retries: int = PARAM_RETRIES) -> None:
        super().__init__(target_system, target_component, timeout_s, retries)
        self.count: int | None = None
        self.received: dict[int, Param] = {}

    @property
    def params(self) -> list[Param]:
        """What has come, in index order."""
        return [self.received[i] for i in sorted(self.received)]

    def missing(self) -> list[int]:
        return [] if self.count is None else [i for i in range(self.count) if i not in self.received]

    def _first(self) -> list[Message]:
        return [mavlink.MAVLink_param_request_list_message(self.target_system, self.target_component)]

    def _resend(self) -> list[Message]:
        if self.count is None:
            return self._first()
        return [mavlink.MAVLink_param_request_read_message(self.target_system, self.target_component, b"", i)
                for i in self.missing()[:PARAM_READ_BATCH]]

    def _waiting_for(self) -> str:
        if self.count is None:
            return "the first PARAM_VALUE"
        missing = self.missing()
        return f"PARAM_VALUE for {len(missing)} of {self.count} parameters (index {missing[0]}, ...)"

    def handle(self, msg: Message, now: float) -> list[Message]:
        if self.done or msg.get_type() != "PARAM_VALUE":
            return []
        p = Param.from_message(msg)
        if not 0 <= p.index < p.count:
            return []  # not a list answer (an echo with index -1, as some autopilots send)
        if p.count != self.count:  # the first answer, or the vehicle's table changed: its count rules
            self.count = p.count
            self.received = {i: q for i, q in self.received.items() if i < p.count}
        if p.index not in self.received:
            self._progress(now)
        self.received[p.index] = p
        if len(self.received) == self.count:
            self._finish()
        return []


class ParamRead(Transfer):
    """PARAM_REQUEST_READ by name -> its PARAM_VALUE."""

    def __init__(self, name: str, target_system: int, target_component: int = AUTOPILOT_COMPONENT_ID,
                 timeout_s: float = PARAM_TIMEOUT_S, retries: int = PARAM_RETRIES) -> None:
        super().__init__(target_system, target_component, timeout_s, retries)
        self.name = name
        self.operation = f"parameter read {name}"
        self.param: Param | None = None

    def _first(self) -> list[Message]:
        return [mavlink.MAVLink_param_request_read_message(self.target_system, self.target_component,
                                                           self.name.encode(), -1)]

    _resend = _first

    def _waiting_for(self) -> str:
        return f"PARAM_VALUE {self.name} (does the vehicle have such a parameter?)"

    def handle(self, msg: Message, now: float) -> list[Message]:
        if self.done or msg.get_type() != "PARAM_VALUE" or param_name(msg.param_id) != self.name:
            return []
        self.param = Param.from_message(msg)
        self._finish()
        return []


class ParamSet(Transfer):
    """PARAM_SET -> the PARAM_VALUE echo of that name. An echo with another value is a refusal
    (ParamRefused: the vehicle kept its value); values go as float32, compared exactly."""

    def __init__(self, name: str, value: float, param_type: int, target_system: int,
                 target_component: int = AUTOPILOT_COMPONENT_ID, timeout_s: float = PARAM_TIMEOUT_S,
                 retries: int = PARAM_RETRIES) -> None:
        super().__init__(target_system, target_component, timeout_s, retries)
        self.name = name
        self.value = float32(value)
        self.param_type = param_type
        self.operation = f"parameter set {name}"
        self.param: Param | None = None

    def _first(self) -> list[Message]:
        return [mavlink.MAVLink_param_set_message(self.target_system, self.target_component, self.name.encode(),
                                                  self.value, self.param_type)]

    _resend = _first

    def _waiting_for(self) -> str:
        return f"PARAM_VALUE {self.name} (the echo of PARAM_SET)"

    def handle(self, msg: Message, now: float) -> list[Message]:
        if self.done or msg.get_type() != "PARAM_VALUE" or param_name(msg.param_id) != self.name:
            return []
        self.param = Param.from_message(msg)
        self._finish()
        if self.param.value != self.value:
            raise ParamRefused(self.name, self.value, self.param.value)
        return []


def refusal_reason(texts: Iterable[tuple[float, int, str]], since: float, until: float,
                   prefixes: Sequence[str] = ()) -> str:
    """The STATUSTEXT that explains a refusal, from (time, severity, text) received in [since, until]:
    the latest starting with one of `prefixes` (the refusal's own words, e.g. "Arming denied"),
    else the latest of severity WARNING or worse; "" when none. Older or milder texts that
    happen to arrive meanwhile ("Mission accepted: 2 items") are not the reason."""
    window = [(severity, text) for t, severity, text in texts if since <= t <= until]
    own = [text for _, text in window if text.startswith(tuple(prefixes))] if prefixes else []
    if own:
        return own[-1]
    serious = [text for severity, text in window if severity <= mavlink.MAV_SEVERITY_WARNING]
    return serious[-1] if serious else ""


# --- The client ----------------------------------------------------------------------------

NETWORK_SCHEMES = ("udpin", "udpout", "udp", "tcp", "tcpin")


def check_port(connect: str, instance: int = 0) -> None:
    """ValueError when the port of a network connection string (plus `instance`) is outside
    0-65535 (a serial string's number is its baud rate: not checked)."""
    port = connect.rpartition(":")[2]
    if connect.partition(":")[0] in NETWORK_SCHEMES and port.isdigit() and not 0 <= int(port) + instance <= 65535:
        raise ValueError(f"port {int(port) + instance} of {connect!r}"
                         f"{f' + instance {instance}' if instance else ''} is outside 0-65535")


def with_instance(connect: str, instance: int) -> str:
    """The connection string with `instance` added to its port (PX4 SITL instance N: port + N);
    ValueError when there is no port, or it ends up outside 0-65535."""
    head, sep, port = connect.rpartition(":")
    if instance != 0 and (not sep or not port.isdigit()):
        raise ValueError(f"--instance needs a connection with a port, got {connect!r}")
    check_port(connect, instance)
    return connect if instance == 0 else f"{head}:{int(port) + instance}"


def _check_udp_port(connect: str) -> None:
    """Refuse a UDP port another program already listens on: pymavlink binds with SO_REUSEADDR,
    so without this check two programs would share the port and each see only part of the traffic."""
    scheme, _, rest = connect.partition(":")
    if scheme not in ("udpin", "udp"):
        return
    host, _, port_text = rest.rpartition(":")
    if not port_text.isdigit() or int(port_text) == 0:
        return
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        probe.bind((host or "0.0.0.0", int(port_text)))
    except OSError as exc:
        if exc.errno == errno.EADDRINUSE:
            raise LinkError(f"UDP port {port_text} is already in use by another program (another octo-gcs, "
                            f"QGroundControl, MAVSDK?); stop it, use --instance, or connect to the other "
                            f"endpoint (udpin:127.0.0.1:14550)") from None
        raise LinkError(f"cannot bind {connect}: {exc.strerror}") from None
    finally:
        probe.close()


def open_mavlink(connect: str, source_system: int = SCRIPT_SYSTEM_ID,
                 source_component: int = GCS_COMPONENT_ID) -> Any:
    """A pymavlink connection (MAVLink 2, common dialect) for a connection string.

    udpin:HOST:PORT listens and answers the last sender; udpout:HOST:PORT sends first;
    tcp:HOST:PORT connects (and reconnects); serial: /dev/ttyX[,BAUD] or DEVICE:BAUD as mavutil reads it.
    """
    try:
        check_port(connect)
    except ValueError as exc:
        raise LinkError(str(exc)) from None
    _check_udp_port(connect)
    try:
        conn = mavutil.mavlink_connection(connect, source_system=source_system, source_component=source_component,
                                          dialect="common", autoreconnect=True, retries=1)
    except (OSError, ValueError, OverflowError) as exc:
        raise LinkError(f"cannot open {connect}: {exc}") from None
    conn.mav.robust_parsing = True
    return conn


@dataclass
class VehicleState:
    """What the client knows of the vehicle, updated from every message it receives."""

    system_id: int | None = None
    armed: bool = False
    custom_mode: int = 0
    mode: str = "unknown"
    system_status: str = "unknown"
    landed_state: int = mavlink.MAV_LANDED_STATE_UNDEFINED
    mission_seq: int | None = None
    mission_total: int | None = None
    mission_state: int = 0
    reached: list[int] = field(default_factory=list)
    last_heartbeat: float = -math.inf
    home: tuple[float, float, float] | None = None
    altitude_m: float | None = None
    t_sim_s: float | None = None
    armable: bool = False  # SYS_STATUS health bit MAV_SYS_STATUS_PREARM_CHECK (MAVSDK's is_armable)
    statustext: deque[tuple[float, int, str]] = field(default_factory=lambda: deque(maxlen=20))


@dataclass(frozen=True)
class ProgressEvent:
    """A step of a flown mission, for progress lines."""

    kind: str  # current, reached, mode, armed, landed, statustext
    text: str
    seq: int | None = None


class Vehicle:
    """A MAVLink connection to one autopilot (component 1), with bounded waits."""

    def __init__(self, connect: str = DEFAULT_CONNECT, *, target_system: int | None = None,
                 source_system: int = SCRIPT_SYSTEM_ID, source_component: int = GCS_COMPONENT_ID,
                 heartbeat: bool = True, on_message: Callable[[Message], None] | None = None) -> None:
        self.connect = connect
        self.conn = open_mavlink(connect, source_system, source_component)
        self.source_system = source_system
        self.target_system = target_system
        self.state = VehicleState(system_id=target_system)
        self.send_heartbeat = heartbeat
        self.listeners: list[Callable[[Message], None]] = [on_message] if on_message else []
        self._next_heartbeat = 0.0

    def __enter__(self) -> Vehicle:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self.conn.close()

    @property
    def local_address(self) -> tuple[str, int]:
        """(host, port) this client's UDP socket is bound to."""
        return self.conn.port.getsockname()

    # -- receiving --------------------------------------------------------------------------

    def send(self, msg: Message) -> None:
        self.conn.mav.send(msg)

    def _service(self, now: float) -> None:
        if self.send_heartbeat and now >= self._next_heartbeat:
            self._next_heartbeat = now + HEARTBEAT_PERIOD_S
            self.conn.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                         mavlink.MAV_STATE_ACTIVE)

    def _from_vehicle(self, msg: Message) -> bool:
        src = msg.get_srcSystem()
        if msg.get_srcComponent() != AUTOPILOT_COMPONENT_ID:
            return False
        if self.target_system is not None and src != self.target_system:
            return False
        target = getattr(msg, "target_system", 0)
        return target in (0, self.source_system)

    def _observe(self, msg: Message) -> None:
        s = self.state
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            s.last_heartbeat = time.monotonic()
            s.armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            s.custom_mode = msg.custom_mode
            s.mode = mode_name(msg.custom_mode)
            s.system_status = enum_name("MAV_STATE", msg.system_status, "MAV_STATE_")
        elif kind == "EXTENDED_SYS_STATE":
            s.landed_state = msg.landed_state
        elif kind == "SYS_STATUS":
            s.armable = bool(msg.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK)
        elif kind == "MISSION_CURRENT":
            s.mission_seq, s.mission_total, s.mission_state = msg.seq, msg.total, msg.mission_state
        elif kind == "MISSION_ITEM_REACHED":
            s.reached.append(msg.seq)
        elif kind == "STATUSTEXT":
            s.statustext.append((time.monotonic(), msg.severity, msg.text))
        elif kind == "HOME_POSITION":
            s.home = (msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3)
        elif kind == "LOCAL_POSITION_NED":
            s.altitude_m, s.t_sim_s = -msg.z, msg.time_boot_ms * 1e-3

    def poll(self, timeout: float) -> Message | None:
        """The next message from the vehicle within timeout seconds (state and listeners updated), or None."""
        deadline = time.monotonic() + max(0.0, timeout)
        while True:
            now = time.monotonic()
            self._service(now)
            msg = self.conn.recv_msg()
            if msg is not None:
                if msg.get_type() == "BAD_DATA" or not self._from_vehicle(msg):
                    continue
                self._observe(msg)
                for listener in self.listeners:
                    listener(msg)
                return msg
            remaining = deadline - now
            if remaining <= 0:
                return None
            wait = min(remaining, self._next_heartbeat - now) if self.send_heartbeat else remaining
            self.conn.select(max(wait, 0.0))

    def wait_for(self, predicate: Callable[[Message | None], bool], timeout: float, what: str) -> None:
        """Poll until predicate(msg) is true (it is also asked with None when nothing came); bounded."""
        deadline = time.monotonic() + timeout
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise VehicleTimeout(f"{what}: not within {timeout:g} s")
            if predicate(self.poll(min(remaining, 0.1))):
                return

    def wait_heartbeat(self, timeout: float = 30.0) -> VehicleState:
        """Wait for a HEARTBEAT of an autopilot (component 1, not a GCS) and lock onto its system id."""
        found: list[int] = []

        def is_autopilot(msg: Message | None) -> bool:
            if (msg is not None and msg.get_type() == "HEARTBEAT" and msg.type != mavlink.MAV_TYPE_GCS
                    and msg.autopilot != mavlink.MAV_AUTOPILOT_INVALID):
                found.append(msg.get_srcSystem())
            return bool(found)
        of = "" if self.target_system is None else f" with system id {self.target_system}"
        what = f"HEARTBEAT from an autopilot{of}"
        try:
            self.wait_for(is_autopilot, timeout, what)
        except VehicleTimeout:
            raise VehicleTimeout(f"no {what} on {self.connect} within {timeout:g} s: is octo-autopilot "
                                 f"running, and sending to this port?") from None
        self.target_system = found[0]
        self.state.system_id = self.target_system
        self._next_heartbeat = 0.0  # a udpin link can send only now that it has heard the vehicle
        self._service(time.monotonic())
        return self.state

    # -- exchanges --------------------------------------------------------------------------

    def _target(self) -> int:
        if self.target_system is None:
            raise VehicleError("no vehicle yet: call wait_heartbeat() first")
        return self.target_system

    def run(self, transfer: Transfer) -> Transfer:
        """Drive a protocol state machine to its end over this connection (bounded by its retries)."""
        for out in transfer.start(time.monotonic()):
            self.send(out)
        while not transfer.done:
            msg = self.poll(max(0.0, transfer.deadline - time.monotonic()))
            now = time.monotonic()
            out = transfer.handle(msg, now) if msg is not None else []
            out += transfer.poll(now)
            for m in out:
                self.send(m)
        return transfer

    def _reason(self, since: float, prefixes: Sequence[str] = ()) -> str:
        """The STATUSTEXT explaining a refusal just received: the autopilot sends it with (or just
        after) the refusal, so wait up to REASON_GRACE_S for it (less once one has come)."""
        deadline = time.monotonic() + REASON_GRACE_S
        while True:
            now = time.monotonic()
            reason = refusal_reason(self.state.statustext, since, now, prefixes)
            if (reason and (not prefixes or reason.startswith(tuple(prefixes)))) or now >= deadline:
                return reason
            self.poll(deadline - now)

    def command(self, command: int, *params: float, timeout_s: float = COMMAND_TIMEOUT_S,
                retries: int = COMMAND_RETRIES) -> None:
        """Send COMMAND_LONG until its COMMAND_ACK; raises CommandError unless ACCEPTED, with the
        vehicle's STATUSTEXT that explains the refusal."""
        sent = time.monotonic()
        try:
            self.run(CommandTransfer(command, params, self._target(), timeout_s=timeout_s, retries=retries))
        except CommandError as exc:
            reason = self._reason(sent, REFUSAL_PREFIXES.get(command, ()))
            raise CommandError(exc.command, exc.result, reason) from None

    def arm(self) -> None:
        self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)

    def disarm(self, force: bool = False) -> None:
        self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, ARM_MAGIC_FORCE if force else 0)

    def set_mode(self, main: int, sub: int = 0) -> None:
        """DO_SET_MODE with a PX4 main/sub mode (p1 custom-mode flag, armed bit as last seen)."""
        armed = mavlink.MAV_MODE_FLAG_SAFETY_ARMED if self.state.armed else 0
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | armed
        self.command(mavlink.MAV_CMD_DO_SET_MODE, base, main, sub)

    def start_mission(self) -> None:
        """MISSION_START (as MAVProxy does); DO_SET_MODE AUTO.MISSION (as MAVSDK does) if unsupported."""
        try:
            self.command(mavlink.MAV_CMD_MISSION_START, 0, 0)
        except CommandError as exc:
            if exc.result != mavlink.MAV_RESULT_UNSUPPORTED:
                raise
            self.set_mode(PX4_MAIN_AUTO, PX4_SUB_MISSION)

    def land(self) -> None:
        """NAV_LAND here (position and yaw NaN: the vehicle's own, as MAVSDK sends it)."""
        nan = math.nan
        self.command(mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, nan, nan, nan, nan)

    def set_message_interval(self, message_id: int, rate_hz: float) -> None:
        """SET_MESSAGE_INTERVAL: rate_hz > 0 sets it, 0 restores the default, < 0 stops the stream."""
        interval = 0.0 if rate_hz == 0 else (-1.0 if rate_hz < 0 else 1e6 / rate_hz)
        self.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, message_id, interval)

    def request_message(self, message_id: int) -> None:
        self.command(mavlink.MAV_CMD_REQUEST_MESSAGE, message_id)

    def takeoff(self, altitude_m: float = math.nan) -> None:
        """NAV_TAKEOFF to altitude_m above home in p7 (NaN: the vehicle's MIS_TKO_ALT), yaw kept."""
        nan = math.nan
        self.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, nan, nan, nan, altitude_m)

    def return_to_launch(self) -> None:
        self.command(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH)

    def params(self) -> list[Param]:
        """Every parameter (PARAM_REQUEST_LIST, missing ones read by index), in index order."""
        t = ParamList(self._target())
        self.run(t)
        return t.params

    def param(self, name: str) -> Param:
        t = ParamRead(name, self._target())
        self.run(t)
        assert t.param is not None
        return t.param

    def set_param(self, name: str, value: float, param_type: int = mavlink.MAV_PARAM_TYPE_REAL32) -> Param:
        """PARAM_SET until the echo; ParamRefused (with the vehicle's STATUSTEXT) if it kept its value."""
        sent = time.monotonic()
        t = ParamSet(name, value, param_type, self._target())
        try:
            self.run(t)
        except ParamRefused as exc:
            raise ParamRefused(exc.name, exc.asked, exc.kept, self._reason(sent, (name,))) from None
        assert t.param is not None
        return t.param

    def upload_mission(self, items: Iterable[MissionItem],
                       progress: Callable[[int, int], None] | None = None) -> MissionUpload:
        """Upload items (renumbered, exactly one current); returns the finished transfer."""
        t = MissionUpload(list(items), self._target(), progress=progress)
        self.run(t)
        return t

    def download_mission(self) -> list[MissionItem]:
        t = MissionDownload(self._target())
        self.run(t)
        return t.items

    def clear_mission(self) -> None:
        self.run(MissionClear(self._target(), AUTOPILOT_COMPONENT_ID, TRANSFER_TIMEOUT_S, TRANSFER_RETRIES))

    # -- flying -----------------------------------------------------------------------------

    def follow_mission(self, total: int, timeout: float, on_event: Callable[[ProgressEvent], None]) -> None:
        """Wait until the started mission of `total` items is complete: MISSION_ITEM_REACHED for the
        last item, or MISSION_CURRENT COMPLETE after it was seen active. Raises VehicleError if
        the vehicle disarms first, VehicleTimeout after timeout seconds."""
        s = self.state
        s.reached.clear()
        seen_active = False
        last = (s.mission_seq, s.mode, s.armed)
        disarmed_at: float | None = None

        def check(msg: Message | None) -> bool:
            nonlocal seen_active, last, disarmed_at
            if disarmed_at is not None and time.monotonic() - disarmed_at > DISARM_GRACE_S:
                raise VehicleError(f"the vehicle disarmed before the mission completed (mode {s.mode}, "
                                   f"item {'?' if s.mission_seq is None else s.mission_seq + 1}/{total})")
            if msg is None:
                return False
            kind = msg.get_type()
            if kind == "MISSION_ITEM_REACHED":
                on_event(ProgressEvent("reached", f"reached item {msg.seq + 1}/{total}", msg.seq))
                if msg.seq == total - 1:
                    return True
            elif kind == "MISSION_CURRENT":
                if msg.mission_state == mavlink.MISSION_STATE_ACTIVE:
                    seen_active = True
                elif msg.mission_state == mavlink.MISSION_STATE_COMPLETE and seen_active:
                    return True
            elif kind == "STATUSTEXT":
                on_event(ProgressEvent("statustext", msg.text))
            now = (s.mission_seq, s.mode, s.armed)
            if now != last:
                if now[0] != last[0] and now[0] is not None:
                    on_event(ProgressEvent("current", f"item {now[0] + 1}/{total}", now[0]))
                if now[1] != last[1]:
                    on_event(ProgressEvent("mode", f"mode {now[1]}"))
                if now[2] != last[2]:
                    on_event(ProgressEvent("armed", "armed" if now[2] else "disarmed"))
                last = now
            if kind == "HEARTBEAT":
                if s.armed:
                    disarmed_at = None
                elif disarmed_at is None:
                    disarmed_at = time.monotonic()  # the last MISSION_ITEM_REACHED may still be on its way
            return False

        self.wait_for(check, timeout, f"mission of {total} items to complete")

    def wait_landed(self, timeout: float) -> None:
        """Wait for EXTENDED_SYS_STATE landed_state ON_GROUND."""
        self.wait_for(lambda _m: self.state.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND, timeout,
                      "landed (EXTENDED_SYS_STATE ON_GROUND)")

    def wait_armable(self, timeout: float, fresh: bool = False) -> None:
        """Wait until SYS_STATUS says the pre-arm checks pass (health bit 0x10000000); with `fresh`,
        a SYS_STATUS received from now on must say so (the last one may predate a refusal)."""
        if fresh:
            self.state.armable = False
        self.wait_for(lambda _m: self.state.armable, timeout, "armable (SYS_STATUS pre-arm checks passed)")

    def wait_armed(self, armed: bool, timeout: float) -> None:
        """Wait for a HEARTBEAT whose armed bit is `armed`."""
        self.wait_for(lambda m: m is not None and m.get_type() == "HEARTBEAT" and self.state.armed == armed,
                      timeout, f"{'armed' if armed else 'disarmed'} (HEARTBEAT)")
