"""The ground client's MAVLink exchanges as socket-free state machines: missions and commands.

A `Transfer` takes messages and the time and returns the messages to send; it owns no socket,
so tests drive it directly, and `gcs_tools.vehicle.Vehicle.run` drives it over a connection
(the parameter exchanges, on the same skeleton, are in gcs_tools.param_transfers).

Mission transfers follow the MAVLink mission protocol as MAVSDK does it: MISSION_COUNT ->
MISSION_REQUEST_INT per item -> MISSION_ITEM_INT -> MISSION_ACK, 0.5 s timeouts, 5 retries
per step (the count is resent; once items flow the vehicle re-requests what it missed, and a
repeat of the last item sent asks a vehicle whose final MISSION_ACK was lost for it again).
Every MAV_MISSION_RESULT and MAV_RESULT other than success raises an exception that names it;
`refusal_reason` picks the vehicle's STATUSTEXT that explains a refusal.
"""
from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from gcs_tools.missions import MissionItemInt, command_name, numbered
from gcs_tools.telemetry_schema import enum_name

AUTOPILOT_COMPONENT_ID = mavlink.MAV_COMP_ID_AUTOPILOT1  # 1
TRANSFER_TIMEOUT_S = 0.5
TRANSFER_RETRIES = 5
COMMAND_TIMEOUT_S = 0.5
COMMAND_RETRIES = 4  # MAVSDK/MAVProxy resend a command 4 times, 0.5 s apart
COMMAND_IN_PROGRESS_TIMEOUT_S = 10.0
MISSION = mavlink.MAV_MISSION_TYPE_MISSION
Message = Any


class VehicleError(Exception):
    """Base class of the client's errors; str() is one line for people."""


class VehicleTimeout(VehicleError):
    """A bounded wait ran out."""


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


class CommandError(VehicleError):
    """A COMMAND_ACK with a MAV_RESULT other than ACCEPTED; carries the vehicle's STATUSTEXT reason."""

    def __init__(self, command: int, result: int, reason: str = "") -> None:
        self.command = command
        self.result = result
        self.result_name = enum_name("MAV_RESULT", result)
        self.reason = reason
        text = f"{command_name(command)} refused: {self.result_name}"
        super().__init__(text + (f"; vehicle says: {reason}" if reason else ""))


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

    def __init__(self, items: Sequence[MissionItemInt], target_system: int,
                 target_component: int = AUTOPILOT_COMPONENT_ID,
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
        self.items: list[MissionItemInt] = []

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
            self.items.append(MissionItemInt.from_message(msg))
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
