"""The mission transfer protocol (MAVLink mission service), socket-free.

Upload is MISSION_COUNT → MISSION_REQUEST_INT per item → MISSION_ITEM_INT (or the legacy
MISSION_ITEM, 39) → MISSION_ACK; the autopilot re-requests an item after ITEM_TIMEOUT_S
(the spec's 250 ms) and gives up after MAX_RETRIES (the spec's 5) with
MAV_MISSION_OPERATION_CANCELLED. Every item is validated when it arrives; the first bad
one ends the transfer with its MAV_MISSION_RESULT. The new mission replaces the stored one
only after the last item is in and valid, so a rejected, cancelled or abandoned upload
leaves the old mission intact (the spec: "A new mission should be fully uploaded and
accepted before the old mission is replaced"). Out-of-sequence items are dropped and the
expected one re-requested (the spec: recoverable, not an error); an item beyond the
announced count is INVALID_SEQUENCE. Download answers MISSION_REQUEST_LIST with
MISSION_COUNT and every MISSION_REQUEST_INT or MISSION_REQUEST with MISSION_ITEM_INT (the
spec says so for the legacy request too). A round trip INT → item → INT is exact.
"""
from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from autopilot.gcs.peer import Peer, Send
from autopilot.vehicle.mission import MAX_ITEMS, MissionItem, MissionStore, Verdict, validate_item
from octo_core.mission_wire import INT32_MAX, xy_scale

ITEM_TIMEOUT_S = 0.25
MAX_RETRIES = 5
ACK_REPEAT_WINDOW_S = 3.0   # a repeated last item after completion gets the ACK again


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
                     mavlink.MAV_MISSION_ACCEPTED),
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
            self._ack(up.peer, mavlink.MAV_MISSION_OPERATION_CANCELLED)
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
            self._ack(peer, mavlink.MAV_MISSION_UNSUPPORTED, msg.mission_type)
            return
        if self.upload is not None and self.upload.peer != peer:
            self._ack(peer, mavlink.MAV_MISSION_DENIED)
            self.statustext(mavlink.MAV_SEVERITY_WARNING, "Mission upload denied: another upload in progress")
            return
        self.upload = None  # a new COUNT from the same peer restarts its upload
        reason = self.deny_change()
        if reason is not None:
            self._ack(peer, mavlink.MAV_MISSION_DENIED)
            self.statustext(mavlink.MAV_SEVERITY_WARNING, f"Mission upload denied: {reason}")
            return
        if msg.count > self.max_items:
            self._ack(peer, mavlink.MAV_MISSION_NO_SPACE)
            self.statustext(mavlink.MAV_SEVERITY_WARNING, f"Mission too long: {msg.count} > {self.max_items}")
            return
        if msg.count == 0:  # the spec: an empty upload is a clear
            self.store.replace(())
            self._ack(peer, mavlink.MAV_MISSION_ACCEPTED)
            return
        self.upload = _Upload(peer, msg.count, [], 0, 0.0)
        self._request(self.upload)

    def _on_item(self, item: MissionItem, mission_type: int, peer: Peer) -> None:
        up = self.upload
        if up is None or up.peer != peer:
            done = self._completed
            if (done is not None and done[0] == peer and item.seq == done[1] - 1
                    and self.clock() - done[2] < ACK_REPEAT_WINDOW_S):
                self._ack(peer, mavlink.MAV_MISSION_ACCEPTED)  # our ACK was lost: say it again
            elif up is None:
                self._ack(peer, mavlink.MAV_MISSION_ERROR)  # an item with no upload going on
            return
        if mission_type != mavlink.MAV_MISSION_TYPE_MISSION:
            self._abort(mavlink.MAV_MISSION_INVALID, "Mission item of another mission type")
            return
        if item.seq >= up.count:
            self._abort(mavlink.MAV_MISSION_INVALID_SEQUENCE, f"Mission item {item.seq} beyond count {up.count}")
            return
        if item.seq != up.next_seq:  # out of sequence: drop it, ask again for the expected one
            if item.seq > up.next_seq:
                self._request(up)
            return
        result = validate_item(item)
        if result != mavlink.MAV_MISSION_ACCEPTED:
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
            self._abort(mavlink.MAV_MISSION_DENIED, f"Mission upload denied: {reason}")
            return
        self.upload = None
        self.store.replace(up.items)
        self._completed = (peer, up.count, self.clock())
        self._ack(peer, mavlink.MAV_MISSION_ACCEPTED)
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
        if up is not None and up.peer == peer and msg.type != mavlink.MAV_MISSION_ACCEPTED:
            self.upload = None
            self.statustext(mavlink.MAV_SEVERITY_INFO, "Mission upload cancelled by the sender")

    # --- download, clear, current -----------------------------------------------------
    def _on_request_list(self, msg: mavlink.MAVLink_message, peer: Peer) -> None:
        count = len(self.store.items) if msg.mission_type == mavlink.MAV_MISSION_TYPE_MISSION else 0
        self.send(peer, mavlink.MAVLink_mission_count_message(peer.sysid, peer.compid, count, msg.mission_type))

    def _on_request(self, msg: mavlink.MAVLink_message, peer: Peer) -> None:
        items = self.store.items
        if msg.mission_type != mavlink.MAV_MISSION_TYPE_MISSION or not 0 <= msg.seq < len(items):
            self._ack(peer, mavlink.MAV_MISSION_INVALID_SEQUENCE, msg.mission_type)
            return
        current = 1 if msg.seq == self.store.current else 0
        self.send(peer, item_to_int(items[msg.seq], peer.sysid, peer.compid, current))

    def _on_clear(self, msg: mavlink.MAVLink_message, peer: Peer) -> None:
        if msg.mission_type not in (mavlink.MAV_MISSION_TYPE_MISSION, mavlink.MAV_MISSION_TYPE_ALL):
            self._ack(peer, mavlink.MAV_MISSION_ACCEPTED, msg.mission_type)  # nothing of that type is stored
            return
        reason = self.deny_change()
        if reason is not None:
            self._ack(peer, mavlink.MAV_MISSION_DENIED, msg.mission_type)
            self.statustext(mavlink.MAV_SEVERITY_WARNING, f"Mission clear denied: {reason}")
            return
        if self.upload is not None:
            self.upload = None
        self.store.replace(())
        self._ack(peer, mavlink.MAV_MISSION_ACCEPTED, msg.mission_type)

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
