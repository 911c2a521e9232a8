"""Mission items, their validation, the stored mission and the mission transfer protocol.

Protocol (MAVLink mission service, MAVLINK_INTEROP "Missions"): upload is MISSION_COUNT →
MISSION_REQUEST_INT per item → MISSION_ITEM_INT (or the legacy MISSION_ITEM, 39) →
MISSION_ACK; the autopilot re-requests an item after ITEM_TIMEOUT_S (the spec's 250 ms)
and gives up after MAX_RETRIES (the spec's 5) with MAV_MISSION_OPERATION_CANCELLED. Every
item is validated when it arrives; the first bad one ends the transfer with its
MAV_MISSION_RESULT. The new mission replaces the stored one only after the last item is
in and valid, so a rejected, cancelled or abandoned upload leaves the old mission intact
(the spec: "A new mission should be fully uploaded and accepted before the old mission is
replaced"). Out-of-sequence items are dropped and the expected one re-requested (the spec:
recoverable, not an error); an item beyond the announced count is INVALID_SEQUENCE.
Download answers MISSION_REQUEST_LIST with MISSION_COUNT and every MISSION_REQUEST_INT or
MISSION_REQUEST with MISSION_ITEM_INT (the spec says so for the legacy request too).

Items are kept in natural units (degrees for global frames, metres for local ones, NaN
where unset): MISSION_ITEM_INT carries latitude/longitude as degE7 and local x/y as
metres × 1e4; INT32_MAX there means "unset" (NaN). A round trip INT → item → INT is exact.
"""
from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

from pymavlink.dialects.v20 import common as mavlink

# The project's own mission items, in the MAV_CMD_USER range (docs/GCS_LINK.md).
MAV_CMD_OCTO_STEP = mavlink.MAV_CMD_WAYPOINT_USER_1    # 31000: paper Case 1, instant step
MAV_CMD_OCTO_CIRCLE = mavlink.MAV_CMD_WAYPOINT_USER_2  # 31001: paper Case 2, circle from the item's start

MAX_ITEMS = 500
ITEM_TIMEOUT_S = 0.25
MAX_RETRIES = 5
ACK_REPEAT_WINDOW_S = 3.0   # a repeated last item after completion gets the ACK again
INT32_MAX = 2**31 - 1

# Bounds of what a mission may ask for (the controller's plausibility bound is 10 km, 100 m/s).
MAX_RANGE_M = 5000.0
MAX_ALTITUDE_M = 5000.0
MAX_SPEED_M_S = 20.0
MAX_ACCEL_M_S2 = 20.0
MAX_RADIUS_M = 1000.0
MAX_TURNS = 1.0e4

GLOBAL_AMSL_FRAMES = (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT)
GLOBAL_RELATIVE_FRAMES = (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
GLOBAL_FRAMES = GLOBAL_AMSL_FRAMES + GLOBAL_RELATIVE_FRAMES
LOCAL_FRAMES = (mavlink.MAV_FRAME_LOCAL_NED,)
POSITION_FRAMES = GLOBAL_FRAMES + LOCAL_FRAMES
ANY_FRAMES = POSITION_FRAMES + (mavlink.MAV_FRAME_MISSION,)

R = mavlink  # MAV_MISSION_RESULT values live in the dialect module


@dataclass(frozen=True)
class MissionItem:
    """One mission item in natural units: x/y degrees (global frames) or metres (local), z as sent."""

    seq: int
    frame: int
    command: int
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    current: int = 0
    autocontinue: int = 1

    @property
    def params(self) -> tuple[float, ...]:
        return (self.param1, self.param2, self.param3, self.param4, self.x, self.y, self.z)


# MISSION_ITEM_INT's x/y by frame (MAVLink spec, every frame, not only those flown here):
# latitude/longitude in degE7, or metres x 1e4; the other frames carry x/y unscaled.
WIRE_DEGE7_FRAMES = frozenset({0, 3, 5, 6, 10, 11})
WIRE_METRE_FRAMES = frozenset({1, 4, 7, 8, 9, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21})


def xy_scale(frame: int) -> float:
    """MISSION_ITEM_INT x/y per natural unit of a frame: 1e7 (degrees), 1e4 (metres) or 1 (raw)."""
    if frame in WIRE_DEGE7_FRAMES:
        return 1e7
    if frame in WIRE_METRE_FRAMES:
        return 1e4
    return 1.0


def item_from_int(msg: mavlink.MAVLink_mission_item_int_message) -> MissionItem:
    """MISSION_ITEM_INT (73) → item (degE7 / m×1e4 → degrees / metres; INT32_MAX → NaN)."""
    s = xy_scale(msg.frame)
    x = math.nan if msg.x == INT32_MAX else msg.x / s
    y = math.nan if msg.y == INT32_MAX else msg.y / s
    return MissionItem(msg.seq, msg.frame, msg.command, msg.param1, msg.param2, msg.param3,
                       msg.param4, x, y, msg.z, msg.current, msg.autocontinue)


def item_from_float(msg: mavlink.MAVLink_mission_item_message) -> MissionItem:
    """Legacy MISSION_ITEM (39): positions already in degrees / metres (may be NaN)."""
    return MissionItem(msg.seq, msg.frame, msg.command, msg.param1, msg.param2, msg.param3,
                       msg.param4, msg.x, msg.y, msg.z, msg.current, msg.autocontinue)


def _to_int32(v: float, scale: float) -> int:
    if not math.isfinite(v):
        return INT32_MAX
    return max(-INT32_MAX, min(INT32_MAX, int(round(v * scale))))


def item_to_int(item: MissionItem, target_system: int, target_component: int,
                current: int) -> mavlink.MAVLink_mission_item_int_message:
    """Item → MISSION_ITEM_INT for a download."""
    s = xy_scale(item.frame)
    return mavlink.MAVLink_mission_item_int_message(
        target_system, target_component, item.seq, item.frame, item.command, current,
        item.autocontinue, item.param1, item.param2, item.param3, item.param4,
        _to_int32(item.x, s), _to_int32(item.y, s), item.z, mavlink.MAV_MISSION_TYPE_MISSION)


# --- validation ------------------------------------------------------------------------

def _finite(v: float) -> bool:
    return math.isfinite(v)


def _optional_nonneg(v: float) -> bool:
    return math.isnan(v) or (_finite(v) and v >= 0.0)


def yaw_ok(v: float) -> bool:
    """A yaw in degrees as items and commands carry it: NaN (keep the heading) or within ±360."""
    return math.isnan(v) or (_finite(v) and abs(v) <= 360.0)


def _position_result(item: MissionItem, optional: bool) -> int:
    """Check x/y/z of a positional item; `optional`: NaN (or 0, 0 in a global frame) means "here"."""
    x, y, z = item.x, item.y, item.z
    unset_xy = math.isnan(x) and math.isnan(y) or (item.frame in GLOBAL_FRAMES and x == 0.0 and y == 0.0)
    if not unset_xy:
        if item.frame in GLOBAL_FRAMES:
            if not (_finite(x) and -90.0 <= x <= 90.0):
                return R.MAV_MISSION_INVALID_PARAM5_X
            if not (_finite(y) and -180.0 <= y <= 180.0):
                return R.MAV_MISSION_INVALID_PARAM6_Y
        else:
            if not (_finite(x) and abs(x) <= MAX_RANGE_M):
                return R.MAV_MISSION_INVALID_PARAM5_X
            if not (_finite(y) and abs(y) <= MAX_RANGE_M):
                return R.MAV_MISSION_INVALID_PARAM6_Y
    elif not optional:
        return R.MAV_MISSION_INVALID_PARAM5_X
    if math.isnan(z):
        return R.MAV_MISSION_ACCEPTED if optional else R.MAV_MISSION_INVALID_PARAM7
    if not _finite(z):
        return R.MAV_MISSION_INVALID_PARAM7
    return R.MAV_MISSION_ACCEPTED


def validate_item(item: MissionItem) -> int:
    """MAV_MISSION_RESULT for one item: ACCEPTED, UNSUPPORTED(_FRAME) or INVALID_PARAMn.

    Ranges beyond the item's own (distance from home, altitude) need home and are checked
    by `feasibility.check_mission` before the mission replaces the stored one.
    """
    c, f = item.command, item.frame
    if c not in SUPPORTED_COMMANDS:
        return R.MAV_MISSION_UNSUPPORTED
    frames = ANY_FRAMES if c in (mavlink.MAV_CMD_DO_CHANGE_SPEED, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH,
                                 mavlink.MAV_CMD_NAV_LAND) else POSITION_FRAMES
    if f not in frames:
        return R.MAV_MISSION_UNSUPPORTED_FRAME
    p1, p2, p3, p4 = item.param1, item.param2, item.param3, item.param4
    if c == mavlink.MAV_CMD_NAV_WAYPOINT:
        if not _optional_nonneg(p1):
            return R.MAV_MISSION_INVALID_PARAM1
        if not (_optional_nonneg(p2) and (math.isnan(p2) or p2 <= MAX_RANGE_M)):
            return R.MAV_MISSION_INVALID_PARAM2
        if not (math.isnan(p3) or _finite(p3)):
            return R.MAV_MISSION_INVALID_PARAM3
        if not yaw_ok(p4):
            return R.MAV_MISSION_INVALID_PARAM4
        return _position_result(item, optional=False)
    if c == mavlink.MAV_CMD_NAV_LOITER_TURNS:
        if not (_finite(p1) and 0.0 < p1 <= MAX_TURNS):
            return R.MAV_MISSION_INVALID_PARAM1
        if not (math.isnan(p3) or (_finite(p3) and abs(p3) <= MAX_RADIUS_M)):
            return R.MAV_MISSION_INVALID_PARAM3
        return _position_result(item, optional=True)
    if c == mavlink.MAV_CMD_NAV_LOITER_TIME:
        if not (_finite(p1) and p1 >= 0.0):
            return R.MAV_MISSION_INVALID_PARAM1
        return _position_result(item, optional=True)
    if c == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
        return R.MAV_MISSION_ACCEPTED
    if c == mavlink.MAV_CMD_NAV_LAND:
        if not yaw_ok(p4):
            return R.MAV_MISSION_INVALID_PARAM4
        if f == mavlink.MAV_FRAME_MISSION:
            return R.MAV_MISSION_ACCEPTED
        return _position_result(replace(item, z=math.nan), optional=True)
    if c == mavlink.MAV_CMD_NAV_TAKEOFF:
        if not yaw_ok(p4):
            return R.MAV_MISSION_INVALID_PARAM4
        return _position_result(item, optional=True) if _finite(item.z) else R.MAV_MISSION_INVALID_PARAM7
    if c == mavlink.MAV_CMD_DO_CHANGE_SPEED:
        if not (math.isnan(p1) or p1 in (0.0, 1.0, 2.0, 3.0)):
            return R.MAV_MISSION_INVALID_PARAM1
        if not (p2 in (-1.0, -2.0) or (_finite(p2) and 0.0 < p2 <= MAX_SPEED_M_S)):
            return R.MAV_MISSION_INVALID_PARAM2
        return R.MAV_MISSION_ACCEPTED
    if c == MAV_CMD_OCTO_STEP:
        if not (_finite(p1) and p1 >= 0.0):
            return R.MAV_MISSION_INVALID_PARAM1
        if not yaw_ok(p4):
            return R.MAV_MISSION_INVALID_PARAM4
        return _position_result(item, optional=False)
    if c == MAV_CMD_OCTO_CIRCLE:
        if not (_finite(p1) and 0.0 < p1 <= MAX_RADIUS_M):
            return R.MAV_MISSION_INVALID_PARAM1
        if not (_finite(p2) and p2 > 0.0):
            return R.MAV_MISSION_INVALID_PARAM2
        w = 2.0 * math.pi / p2
        if p1 * w > MAX_SPEED_M_S or p1 * w * w > MAX_ACCEL_M_S2:
            return R.MAV_MISSION_INVALID_PARAM2
        if not (_finite(p3) and 0.0 < p3 <= MAX_TURNS):
            return R.MAV_MISSION_INVALID_PARAM3
        if not yaw_ok(p4):
            return R.MAV_MISSION_INVALID_PARAM4
        return _position_result(item, optional=False)
    return R.MAV_MISSION_UNSUPPORTED  # pragma: no cover - SUPPORTED_COMMANDS is exhaustive


SUPPORTED_COMMANDS = frozenset((
    mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_CMD_NAV_LOITER_TURNS, mavlink.MAV_CMD_NAV_LOITER_TIME,
    mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_CMD_NAV_TAKEOFF,
    mavlink.MAV_CMD_DO_CHANGE_SPEED, MAV_CMD_OCTO_STEP, MAV_CMD_OCTO_CIRCLE))


# --- the stored mission ----------------------------------------------------------------

class MissionStore:
    """The vehicle's mission (a tuple of items, replaced whole) and its current item."""

    def __init__(self) -> None:
        self.items: tuple[MissionItem, ...] = ()
        self.current = 0
        self.listeners: list[Callable[[], None]] = []  # told after every replacement

    def replace(self, items: Sequence[MissionItem]) -> None:
        self.items = tuple(items)
        self.current = 0
        for listener in self.listeners:
            listener()


@dataclass(frozen=True)
class Verdict:
    """A MAV_MISSION_RESULT for a whole mission and the STATUSTEXTs that explain a refusal."""

    result: int
    texts: tuple[str, ...] = ()

    @property
    def ok(self) -> bool:
        return self.result == R.MAV_MISSION_ACCEPTED


@dataclass(frozen=True)
class Peer:
    """Who a message came from: the endpoint it arrived on and its MAVLink address."""

    link: str
    sysid: int
    compid: int


Send = Callable[[Peer, mavlink.MAVLink_message], None]


@dataclass
class _Upload:
    peer: Peer
    count: int
    items: list[MissionItem]
    next_seq: int
    last_request_at: float
    retries: int = 0
RESULT_HISTORY = 256  # MISSION_ACK results kept: a long session's memory stays flat


class MissionProtocol:
    """Upload, download, clear and set-current, as the mission service specifies (no sockets).

    `deny_change()` returns a reason when the stored mission may not be replaced now (the
    Commander: while it flies that mission); `check_mission(items)` returns the
    `feasibility.Verdict` for the whole new mission (it needs home and the parameters);
    `set_current(seq)` returns None or the reason it could not. `send(peer, msg)` answers
    on the endpoint the peer talks on.
    """

    def __init__(self, store: MissionStore, send: Send, *,
                 deny_change: Callable[[], str | None] = lambda: None,
                 check_mission: Callable[[Sequence[MissionItem]], Verdict] = lambda items: Verdict(
                     R.MAV_MISSION_ACCEPTED),
                 set_current: Callable[[int], str | None] | None = None,
                 statustext: Callable[[int, str], None] = lambda severity, text: None,
                 clock: Callable[[], float] = time.monotonic, max_items: int = MAX_ITEMS,
                 item_timeout_s: float = ITEM_TIMEOUT_S, max_retries: int = MAX_RETRIES) -> None:
        self.store = store
        self.send = send
        self.deny_change = deny_change
        self.check_mission = check_mission
        self.set_current = set_current or self._set_current_default
        self.statustext = statustext
        self.clock = clock
        self.max_items = max_items
        self.item_timeout_s = item_timeout_s
        self.max_retries = max_retries
        self.upload: _Upload | None = None
        self._completed: tuple[Peer, int, float] | None = None  # (peer, count, time) of the last upload
        self.results: deque[int] = deque(maxlen=RESULT_HISTORY)  # the latest MISSION_ACK types sent (logs, tests)

    # --- dispatch ---------------------------------------------------------------------
    def handle(self, msg: mavlink.MAVLink_message, peer: Peer) -> bool:
        """Absorb one message; True if it was a mission-protocol message."""
        t = msg.get_type()
        handler = {
            "MISSION_COUNT": self._on_count,
            "MISSION_ITEM_INT": lambda m, p: self._on_item(item_from_int(m), m.mission_type, p),
            "MISSION_ITEM": lambda m, p: self._on_item(item_from_float(m), m.mission_type, p),
            "MISSION_REQUEST_LIST": self._on_request_list,
            "MISSION_REQUEST_INT": self._on_request,
            "MISSION_REQUEST": self._on_request,
            "MISSION_CLEAR_ALL": self._on_clear,
            "MISSION_SET_CURRENT": self._on_set_current,
            "MISSION_ACK": self._on_ack,
        }.get(t)
        if handler is None:
            return False
        handler(msg, peer)
        return True

    def poll(self) -> None:
        """Re-request the expected item after a timeout; give up after max_retries."""
        up = self.upload
        if up is None or self.clock() - up.last_request_at < self.item_timeout_s:
            return
        if up.retries >= self.max_retries:
            self.upload = None
            self._ack(up.peer, R.MAV_MISSION_OPERATION_CANCELLED)
            self.statustext(mavlink.MAV_SEVERITY_WARNING, f"Mission upload timed out at item {up.next_seq}")
            return
        up.retries += 1
        self._request(up)

    # --- upload -----------------------------------------------------------------------
    def _ack(self, peer: Peer, result: int, mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION) -> None:
        self.results.append(result)
        self.send(peer, mavlink.MAVLink_mission_ack_message(peer.sysid, peer.compid, result, mission_type))

    def _request(self, up: _Upload) -> None:
        up.last_request_at = self.clock()
        self.send(up.peer, mavlink.MAVLink_mission_request_int_message(
            up.peer.sysid, up.peer.compid, up.next_seq, mavlink.MAV_MISSION_TYPE_MISSION))

    def _on_count(self, msg: mavlink.MAVLink_message, peer: Peer) -> None:
        if msg.mission_type != mavlink.MAV_MISSION_TYPE_MISSION:  # no fence or rally storage
            self._ack(peer, R.MAV_MISSION_UNSUPPORTED, msg.mission_type)
            return
        if self.upload is not None and self.upload.peer != peer:
            self._ack(peer, R.MAV_MISSION_DENIED)
            self.statustext(mavlink.MAV_SEVERITY_WARNING, "Mission upload denied: another upload in progress")
            return
        self.upload = None  # a new COUNT from the same peer restarts its upload
        reason = self.deny_change()
        if reason is not None:
            self._ack(peer, R.MAV_MISSION_DENIED)
            self.statustext(mavlink.MAV_SEVERITY_WARNING, f"Mission upload denied: {reason}")
            return
        if msg.count > self.max_items:
            self._ack(peer, R.MAV_MISSION_NO_SPACE)
            self.statustext(mavlink.MAV_SEVERITY_WARNING, f"Mission too long: {msg.count} > {self.max_items}")
            return
        if msg.count == 0:  # the spec: an empty upload is a clear
            self.store.replace(())
            self._ack(peer, R.MAV_MISSION_ACCEPTED)
            return
        self.upload = _Upload(peer, msg.count, [], 0, 0.0)
        self._request(self.upload)

    def _on_item(self, item: MissionItem, mission_type: int, peer: Peer) -> None:
        up = self.upload
        if up is None or up.peer != peer:
            done = self._completed
            if (done is not None and done[0] == peer and item.seq == done[1] - 1
                    and self.clock() - done[2] < ACK_REPEAT_WINDOW_S):
                self._ack(peer, R.MAV_MISSION_ACCEPTED)  # our ACK was lost: say it again
            elif up is None:
                self._ack(peer, R.MAV_MISSION_ERROR)  # an item with no upload going on
            return
        if mission_type != mavlink.MAV_MISSION_TYPE_MISSION:
            self._abort(R.MAV_MISSION_INVALID, "Mission item of another mission type")
            return
        if item.seq >= up.count:
            self._abort(R.MAV_MISSION_INVALID_SEQUENCE, f"Mission item {item.seq} beyond count {up.count}")
            return
        if item.seq != up.next_seq:  # out of sequence: drop it, ask again for the expected one
            if item.seq > up.next_seq:
                self._request(up)
            return
        result = validate_item(item)
        if result != R.MAV_MISSION_ACCEPTED:
            self._abort(result, f"Mission item {item.seq} rejected: {_RESULT_NAMES.get(result, result)}")
            return
        up.items.append(item)
        up.next_seq += 1
        up.retries = 0
        if up.next_seq < up.count:
            self._request(up)
            return
        verdict = self.check_mission(up.items)
        if not verdict.ok:
            self._abort(verdict.result, *verdict.texts)
            return
        reason = self.deny_change()  # the vehicle may have started flying meanwhile
        if reason is not None:
            self._abort(R.MAV_MISSION_DENIED, f"Mission upload denied: {reason}")
            return
        self.upload = None
        self.store.replace(up.items)
        self._completed = (peer, up.count, self.clock())
        self._ack(peer, R.MAV_MISSION_ACCEPTED)
        self.statustext(mavlink.MAV_SEVERITY_INFO, f"Mission accepted: {up.count} items")

    def _abort(self, result: int, *texts: str) -> None:
        up = self.upload
        assert up is not None
        self.upload = None
        self._ack(up.peer, result)
        for text in texts:
            self.statustext(mavlink.MAV_SEVERITY_WARNING, text)

    def _on_ack(self, msg: mavlink.MAVLink_message, peer: Peer) -> None:
        """A GCS cancels an upload with an error ACK (the spec's "Canceling Operations")."""
        up = self.upload
        if up is not None and up.peer == peer and msg.type != R.MAV_MISSION_ACCEPTED:
            self.upload = None
            self.statustext(mavlink.MAV_SEVERITY_INFO, "Mission upload cancelled by the sender")

    # --- download, clear, current -----------------------------------------------------
    def _on_request_list(self, msg: mavlink.MAVLink_message, peer: Peer) -> None:
        count = len(self.store.items) if msg.mission_type == mavlink.MAV_MISSION_TYPE_MISSION else 0
        self.send(peer, mavlink.MAVLink_mission_count_message(peer.sysid, peer.compid, count, msg.mission_type))

    def _on_request(self, msg: mavlink.MAVLink_message, peer: Peer) -> None:
        items = self.store.items
        if msg.mission_type != mavlink.MAV_MISSION_TYPE_MISSION or not 0 <= msg.seq < len(items):
            self._ack(peer, R.MAV_MISSION_INVALID_SEQUENCE, msg.mission_type)
            return
        current = 1 if msg.seq == self.store.current else 0
        self.send(peer, item_to_int(items[msg.seq], peer.sysid, peer.compid, current))

    def _on_clear(self, msg: mavlink.MAVLink_message, peer: Peer) -> None:
        if msg.mission_type not in (mavlink.MAV_MISSION_TYPE_MISSION, mavlink.MAV_MISSION_TYPE_ALL):
            self._ack(peer, R.MAV_MISSION_ACCEPTED, msg.mission_type)  # nothing of that type is stored
            return
        reason = self.deny_change()
        if reason is not None:
            self._ack(peer, R.MAV_MISSION_DENIED, msg.mission_type)
            self.statustext(mavlink.MAV_SEVERITY_WARNING, f"Mission clear denied: {reason}")
            return
        if self.upload is not None:
            self.upload = None
        self.store.replace(())
        self._ack(peer, R.MAV_MISSION_ACCEPTED, msg.mission_type)

    def _on_set_current(self, msg: mavlink.MAVLink_message, peer: Peer) -> None:
        """MISSION_SET_CURRENT: success is the MISSION_CURRENT broadcast, failure a STATUSTEXT (spec)."""
        reason = self.set_current(msg.seq)
        if reason is not None:
            self.statustext(mavlink.MAV_SEVERITY_WARNING, f"Set current item {msg.seq} failed: {reason}")

    def _set_current_default(self, seq: int) -> str | None:
        if not 0 <= seq < len(self.store.items):
            return "no such item"
        self.store.current = seq
        return None


_RESULT_NAMES = {v: k.replace("MAV_MISSION_", "") for k, v in vars(mavlink).items()
                 if k.startswith("MAV_MISSION_") and not k.startswith("MAV_MISSION_TYPE")
                 and isinstance(v, int) and not k.endswith("ENUM_END")}
