"""Mission protocol against the MAVLink mission service: upload, download, clear, set current,
every error path, and an upload over a link that drops 10 % of the packets."""
from __future__ import annotations

import math
import random

import pytest
from pymavlink.dialects.v20 import common as mavlink

from autopilot.gcs.mission_protocol import ITEM_TIMEOUT_S, MAX_RETRIES, MissionProtocol, item_from_int, item_to_int
from autopilot.gcs.peer import Peer
from autopilot.vehicle.feasibility import check_mission
from autopilot.vehicle.mission import MissionItem, MissionStore, validate_item
from autopilot.vehicle.phases import FlightSettings
from octo_core.geodesy import DEFAULT_HOME, LocalTangentPlane
from octo_core.mission_wire import MAV_CMD_OCTO_CIRCLE, MAV_CMD_OCTO_STEP

M = mavlink
GCS = Peer("ep0", 255, 190)
LTP = LocalTangentPlane(DEFAULT_HOME)
HOME_LAT7, HOME_LON7 = int(DEFAULT_HOME.lat_deg * 1e7), int(DEFAULT_HOME.lon_deg * 1e7)


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


_codec = M.MAVLink(None, 255, 190)
_codec.robust_parsing = True


def wire(msg: M.MAVLink_message) -> M.MAVLink_message:
    """Through the bytes and back (float32 rounding, field packing, as on a real link)."""
    return _codec.parse_buffer(msg.pack(_codec))[0]


class Harness:
    """A MissionProtocol whose answers are collected; `deny` makes it refuse changes."""

    def __init__(self, max_items: int = 500, landed: bool = True) -> None:
        self.clock = Clock()
        self.settings = FlightSettings()
        self.store = MissionStore()
        self.out: list[M.MAVLink_message] = []
        self.texts: list[str] = []
        self.deny: str | None = None
        self.proto = MissionProtocol(self.store, lambda peer, m: self.out.append(wire(m)),
                                     deny_change=lambda: self.deny,
                                     check_mission=lambda items: check_mission(items, LTP, self.settings, landed),
                                     statustext=lambda sev, text: self.texts.append(text),
                                     clock=self.clock, max_items=max_items)

    def feed(self, msg: M.MAVLink_message, peer: Peer = GCS) -> list[M.MAVLink_message]:
        self.out.clear()
        self.proto.handle(wire(msg), peer)
        return list(self.out)

    def upload(self, items: list[M.MAVLink_message], peer: Peer = GCS) -> M.MAVLink_message:
        """A well-behaved GCS: COUNT, then each requested item; returns the final MISSION_ACK."""
        out = self.feed(M.MAVLink_mission_count_message(1, 1, len(items), 0), peer)
        for _ in range(len(items) + 2):
            assert len(out) == 1, out
            if out[0].get_type() == "MISSION_ACK":
                return out[0]
            assert out[0].get_type() == "MISSION_REQUEST_INT"
            out = self.feed(items[out[0].seq], peer)
        raise AssertionError("upload did not finish")


def wp(seq: int, north: float = 1.0, east: float = 2.0, alt: float = 3.0, **kw) -> M.MAVLink_mission_item_int_message:
    """A NAV_WAYPOINT in the global relative-altitude frame (MAVSDK's frame 6) near home."""
    lat, lon, _ = LTP.ned_to_geodetic([north, east, 0.0])
    f = dict(frame=M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, command=M.MAV_CMD_NAV_WAYPOINT, p1=0.0, p2=0.0, p3=0.0,
             p4=math.nan, x=int(round(lat * 1e7)), y=int(round(lon * 1e7)), z=alt)
    f.update(kw)
    return M.MAVLink_mission_item_int_message(1, 1, seq, f["frame"], f["command"], 1 if seq == 0 else 0, 1,
                                              f["p1"], f["p2"], f["p3"], f["p4"], f["x"], f["y"], f["z"], 0)


def circle_items() -> list[M.MAVLink_mission_item_int_message]:
    """The paper's Case 2 mission in the local frame (x, y metres x 1e4)."""
    return [M.MAVLink_mission_item_int_message(1, 1, 0, M.MAV_FRAME_LOCAL_NED, MAV_CMD_OCTO_CIRCLE, 1, 1,
                                               0.25, 10.0, 4.0, 0.0, 0, 0, -5.0, 0),
            M.MAVLink_mission_item_int_message(1, 1, 1, M.MAV_FRAME_LOCAL_NED, M.MAV_CMD_NAV_LAND, 0, 1,
                                               0.0, 0.0, 0.0, math.nan, 0, 2500, 0.0, 0)]


def test_upload_follows_the_spec_sequence_and_replaces_the_mission() -> None:
    h = Harness()
    items = circle_items()
    out = h.feed(M.MAVLink_mission_count_message(1, 1, 2, 0))
    assert [m.get_type() for m in out] == ["MISSION_REQUEST_INT"] and out[0].seq == 0
    assert (out[0].target_system, out[0].target_component) == (GCS.sysid, GCS.compid)
    out = h.feed(items[0])
    assert out[0].get_type() == "MISSION_REQUEST_INT" and out[0].seq == 1
    assert h.store.items == ()  # nothing replaced before the last item
    out = h.feed(items[1])
    assert out[0].get_type() == "MISSION_ACK" and out[0].type == M.MAV_MISSION_ACCEPTED
    assert [i.command for i in h.store.items] == [MAV_CMD_OCTO_CIRCLE, M.MAV_CMD_NAV_LAND]
    assert h.store.items[1].y == pytest.approx(0.25)  # local x/y are metres x 1e4 in the INT message


def test_download_round_trips_exactly() -> None:
    h = Harness()
    items = [wp(0), wp(1, 5.0, -3.0, 7.5, p1=2.0, p2=0.3, p4=90.0)] + circle_items()
    for i, m in enumerate(items):
        m.seq = i
    assert h.upload(items).type == M.MAV_MISSION_ACCEPTED
    out = h.feed(M.MAVLink_mission_request_list_message(1, 1, 0))
    assert out[0].get_type() == "MISSION_COUNT" and out[0].count == 4
    for i, sent in enumerate(map(wire, items)):
        got = h.feed(M.MAVLink_mission_request_int_message(1, 1, i, 0))[0]
        assert got.get_type() == "MISSION_ITEM_INT"
        for f in ("seq", "frame", "command", "x", "y", "autocontinue"):
            assert getattr(got, f) == getattr(sent, f), f
        for f in ("param1", "param2", "param3", "param4", "z"):
            a, b = getattr(got, f), getattr(sent, f)
            assert a == b or (math.isnan(a) and math.isnan(b)), f
    # the legacy MISSION_REQUEST is answered with MISSION_ITEM_INT too (the spec says so)
    assert h.feed(M.MAVLink_mission_request_message(1, 1, 0, 0))[0].get_type() == "MISSION_ITEM_INT"
    bad = h.feed(M.MAVLink_mission_request_int_message(1, 1, 9, 0))[0]
    assert bad.get_type() == "MISSION_ACK" and bad.type == M.MAV_MISSION_INVALID_SEQUENCE


def test_legacy_float_mission_item_accepted_with_nan_coordinates() -> None:
    h = Harness()
    h.feed(M.MAVLink_mission_count_message(1, 1, 2, 0))
    out = h.feed(M.MAVLink_mission_item_message(1, 1, 0, M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_CMD_NAV_TAKEOFF, 1, 1,
                                                0.0, 0.0, 0.0, math.nan, math.nan, math.nan, 2.5, 0))
    assert out[0].get_type() == "MISSION_REQUEST_INT" and out[0].seq == 1
    lat, lon, _ = LTP.ned_to_geodetic([3.0, 0.0, 0.0])
    out = h.feed(M.MAVLink_mission_item_message(1, 1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_CMD_NAV_WAYPOINT, 0, 1,
                                                0.0, 0.0, 0.0, math.nan, lat, lon, 2.5, 0))
    assert out[0].type == M.MAV_MISSION_ACCEPTED
    assert math.isnan(h.store.items[0].x) and h.store.items[1].x == pytest.approx(lat, abs=1e-6)


def _rejects(item: M.MAVLink_mission_item_int_message, result: int) -> None:
    """Uploading [good waypoint, item] is refused with `result`; the stored mission is unchanged."""
    h = Harness()
    assert h.upload(circle_items()).type == M.MAV_MISSION_ACCEPTED
    before = h.store.items
    item.seq = 1
    ack = h.upload([wp(0), item])
    assert ack.get_type() == "MISSION_ACK" and ack.type == result, (ack.type, result)
    assert h.store.items == before
    assert h.proto.upload is None and h.texts


@pytest.mark.parametrize("kw, result", [
    (dict(frame=M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT), M.MAV_MISSION_UNSUPPORTED_FRAME),
    (dict(frame=M.MAV_FRAME_LOCAL_ENU), M.MAV_MISSION_UNSUPPORTED_FRAME),
    (dict(command=M.MAV_CMD_NAV_SPLINE_WAYPOINT), M.MAV_MISSION_UNSUPPORTED),
    (dict(command=M.MAV_CMD_DO_SET_SERVO), M.MAV_MISSION_UNSUPPORTED),
    (dict(p1=-1.0), M.MAV_MISSION_INVALID_PARAM1),
    (dict(p1=math.inf), M.MAV_MISSION_INVALID_PARAM1),
    (dict(p2=-0.5), M.MAV_MISSION_INVALID_PARAM2),
    (dict(p4=math.inf), M.MAV_MISSION_INVALID_PARAM4),
    (dict(x=95 * 10**7), M.MAV_MISSION_INVALID_PARAM5_X),
    (dict(y=-181 * 10**7), M.MAV_MISSION_INVALID_PARAM6_Y),
    (dict(z=math.nan), M.MAV_MISSION_INVALID_PARAM7),
    (dict(z=math.inf), M.MAV_MISSION_INVALID_PARAM7),
    (dict(z=9000.0), M.MAV_MISSION_INVALID_PARAM7),          # above MAX_ALTITUDE_M
    (dict(x=HOME_LAT7 + 10**6), M.MAV_MISSION_INVALID_PARAM5_X),  # 11 km from home
    (dict(command=MAV_CMD_OCTO_CIRCLE, frame=M.MAV_FRAME_LOCAL_NED, p1=0.0, p2=10.0, p3=4.0, x=0, y=0, z=-5.0),
     M.MAV_MISSION_INVALID_PARAM1),
    (dict(command=MAV_CMD_OCTO_CIRCLE, frame=M.MAV_FRAME_LOCAL_NED, p1=5.0, p2=0.5, p3=4.0, x=0, y=0, z=-5.0),
     M.MAV_MISSION_INVALID_PARAM2),                            # 63 m/s around the circle
    (dict(command=MAV_CMD_OCTO_CIRCLE, frame=M.MAV_FRAME_LOCAL_NED, p1=0.25, p2=10.0, p3=math.nan, x=0, y=0,
          z=-5.0), M.MAV_MISSION_INVALID_PARAM3),
    (dict(command=MAV_CMD_OCTO_STEP, frame=M.MAV_FRAME_LOCAL_NED, p1=-2.0, x=10000, y=10000, z=-1.0),
     M.MAV_MISSION_INVALID_PARAM1),
    (dict(command=M.MAV_CMD_DO_CHANGE_SPEED, frame=M.MAV_FRAME_MISSION, p1=1.0, p2=99.0), M.MAV_MISSION_INVALID_PARAM2),
    (dict(command=M.MAV_CMD_DO_CHANGE_SPEED, frame=M.MAV_FRAME_MISSION, p1=7.0, p2=1.0), M.MAV_MISSION_INVALID_PARAM1),
    (dict(command=M.MAV_CMD_NAV_LOITER_TURNS, p1=0.0), M.MAV_MISSION_INVALID_PARAM1),
    (dict(command=M.MAV_CMD_NAV_LOITER_TIME, p1=math.nan), M.MAV_MISSION_INVALID_PARAM1),
    (dict(command=M.MAV_CMD_NAV_TAKEOFF, z=math.nan), M.MAV_MISSION_INVALID_PARAM7),
])
def test_every_malformed_item_gets_its_result_and_leaves_the_mission(kw: dict, result: int) -> None:
    _rejects(wp(1, **kw), result)


def test_nan_allowed_where_the_spec_allows_it() -> None:
    items = [M.MAVLink_mission_item_int_message(1, 1, 0, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_NAV_TAKEOFF,
                                                1, 1, math.nan, math.nan, math.nan, math.nan, 0, 0, 2.0, 0),
             wp(1, p1=math.nan, p2=math.nan, p3=math.nan, p4=math.nan),
             M.MAVLink_mission_item_int_message(1, 1, 2, M.MAV_FRAME_MISSION, M.MAV_CMD_DO_CHANGE_SPEED, 0, 1,
                                                1.0, 2.0, -1.0, 0.0, 0, 0, math.nan, 0),
             M.MAVLink_mission_item_int_message(1, 1, 3, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_NAV_LAND,
                                                0, 1, 0.0, 0.0, 0.0, math.nan, 0, 0, 0.0, 0),
             M.MAVLink_mission_item_int_message(1, 1, 4, M.MAV_FRAME_MISSION, M.MAV_CMD_NAV_RETURN_TO_LAUNCH,
                                                0, 1, 0.0, 0.0, 0.0, 0.0, 0, 0, 0.0, 0)]
    assert Harness().upload(items).type == M.MAV_MISSION_ACCEPTED


def test_too_many_items_is_no_space_and_unknown_mission_types_unsupported() -> None:
    h = Harness(max_items=500)
    assert h.feed(M.MAVLink_mission_count_message(1, 1, 501, 0))[0].type == M.MAV_MISSION_NO_SPACE
    ack = h.feed(M.MAVLink_mission_count_message(1, 1, 3, M.MAV_MISSION_TYPE_FENCE))[0]
    assert ack.type == M.MAV_MISSION_UNSUPPORTED and ack.mission_type == M.MAV_MISSION_TYPE_FENCE
    # fence and rally downloads are empty (QGroundControl asks for them)
    assert h.feed(M.MAVLink_mission_request_list_message(1, 1, M.MAV_MISSION_TYPE_RALLY))[0].count == 0


def test_denied_while_flying_the_mission_keeps_it() -> None:
    h = Harness()
    assert h.upload(circle_items()).type == M.MAV_MISSION_ACCEPTED
    before = h.store.items
    h.deny = "flying this mission"
    assert h.feed(M.MAVLink_mission_count_message(1, 1, 1, 0))[0].type == M.MAV_MISSION_DENIED
    assert h.feed(M.MAVLink_mission_clear_all_message(1, 1, 0))[0].type == M.MAV_MISSION_DENIED
    assert h.feed(M.MAVLink_mission_count_message(1, 1, 0, 0))[0].type == M.MAV_MISSION_DENIED
    assert h.store.items == before
    # the vehicle started flying it during an upload: refused at the end
    h.deny = None
    h.feed(M.MAVLink_mission_count_message(1, 1, 1, 0))
    h.deny = "flying this mission"
    assert h.feed(wp(0))[0].type == M.MAV_MISSION_DENIED and h.store.items == before


def test_clear_and_empty_upload() -> None:
    h = Harness()
    assert h.upload(circle_items()).type == M.MAV_MISSION_ACCEPTED
    assert h.feed(M.MAVLink_mission_clear_all_message(1, 1, 0))[0].type == M.MAV_MISSION_ACCEPTED
    assert h.store.items == ()
    assert h.upload(circle_items()).type == M.MAV_MISSION_ACCEPTED
    assert h.feed(M.MAVLink_mission_count_message(1, 1, 0, 0))[0].type == M.MAV_MISSION_ACCEPTED
    assert h.store.items == ()


def test_out_of_sequence_items_are_dropped_and_rerequested() -> None:
    h = Harness()
    items = [wp(i, north=float(i)) for i in range(3)]
    h.feed(M.MAVLink_mission_count_message(1, 1, 3, 0))
    h.feed(items[0])
    out = h.feed(items[2])  # seq 1 was lost: ask again for 1
    assert out[0].get_type() == "MISSION_REQUEST_INT" and out[0].seq == 1
    assert h.feed(items[0]) == []  # a stale duplicate is dropped silently
    h.feed(items[1])
    assert h.feed(items[2])[0].type == M.MAV_MISSION_ACCEPTED
    assert [round(i.x, 7) for i in h.store.items] == [round(item_from_int(m).x, 7) for m in items]


def test_item_beyond_count_is_invalid_sequence() -> None:
    h = Harness()
    h.upload(circle_items())
    before = h.store.items
    h.feed(M.MAVLink_mission_count_message(1, 1, 2, 0))
    assert h.feed(wp(5))[0].type == M.MAV_MISSION_INVALID_SEQUENCE
    assert h.store.items == before


def test_timeout_rerequests_then_gives_up_and_keeps_the_old_mission() -> None:
    h = Harness()
    h.upload(circle_items())
    before = h.store.items
    h.feed(M.MAVLink_mission_count_message(1, 1, 3, 0))
    h.feed(wp(0))
    h.out.clear()
    for _ in range(MAX_RETRIES):
        h.clock.t += ITEM_TIMEOUT_S + 0.01
        h.proto.poll()
    assert [m.seq for m in h.out] == [1] * MAX_RETRIES
    h.clock.t += ITEM_TIMEOUT_S + 0.01
    h.proto.poll()
    assert h.out[-1].get_type() == "MISSION_ACK" and h.out[-1].type == M.MAV_MISSION_OPERATION_CANCELLED
    assert h.store.items == before and h.proto.upload is None


def test_cancel_by_the_sender_and_other_peers() -> None:
    h = Harness()
    h.feed(M.MAVLink_mission_count_message(1, 1, 2, 0))
    other = Peer("ep1", 245, 190)
    assert h.feed(M.MAVLink_mission_count_message(1, 1, 2, 0), other)[0].type == M.MAV_MISSION_DENIED
    assert h.feed(wp(0), other) == []  # items of someone else's upload are ignored
    h.feed(M.MAVLink_mission_ack_message(1, 1, M.MAV_MISSION_OPERATION_CANCELLED, 0))
    assert h.proto.upload is None and h.store.items == ()
    assert h.feed(wp(0))[0].type == M.MAV_MISSION_ERROR  # an item with no upload


def test_lost_final_ack_is_repeated_for_the_repeated_last_item() -> None:
    h = Harness()
    items = circle_items()
    assert h.upload(items).type == M.MAV_MISSION_ACCEPTED
    again = h.feed(items[1])
    assert again[0].get_type() == "MISSION_ACK" and again[0].type == M.MAV_MISSION_ACCEPTED


def test_set_current() -> None:
    h = Harness()
    h.upload(circle_items())
    h.feed(M.MAVLink_mission_set_current_message(1, 1, 1))
    assert h.store.current == 1
    h.texts.clear()
    h.feed(M.MAVLink_mission_set_current_message(1, 1, 7))
    assert h.store.current == 1 and h.texts  # failure is a STATUSTEXT (spec)


def test_int_round_trip_and_validation_of_paper_items() -> None:
    for m in circle_items():
        item = item_from_int(wire(m))
        back = item_to_int(item, 1, 1, 0)
        assert (back.x, back.y) == (m.x, m.y)
        assert validate_item(item) == M.MAV_MISSION_ACCEPTED
    step = MissionItem(0, M.MAV_FRAME_LOCAL_NED, MAV_CMD_OCTO_STEP, 20.0, 0.0, 0.0, 57.29578, 1.0, 1.0, -1.0)
    assert validate_item(step) == M.MAV_MISSION_ACCEPTED


class LossyGcs:
    """A GCS uploading over a link that drops each packet with probability `loss` (seeded).

    It answers each MISSION_REQUEST_INT with the item and, when nothing comes for 0.5 s,
    resends what it sent last (MAVSDK's behaviour: 5 tries, 0.5 s apart, per step).
    """

    def __init__(self, harness: Harness, items: list, loss: float, seed: int) -> None:
        self.h = harness
        self.items = items
        self.rng = random.Random(seed)
        self.loss = loss
        self.last_sent: M.MAVLink_message = M.MAVLink_mission_count_message(1, 1, len(items), 0)
        self.last_time = 0.0
        self.ack: M.MAVLink_message | None = None
        self.dropped = 0
        self.sent = 0

    def _to_vehicle(self, msg: M.MAVLink_message) -> list[M.MAVLink_message]:
        self.sent += 1
        self.last_sent, self.last_time = msg, self.h.clock.t
        if self.rng.random() < self.loss:
            self.dropped += 1
            return []
        return self.h.feed(msg)

    def _to_gcs(self, msgs: list[M.MAVLink_message]) -> list[M.MAVLink_message]:
        kept = []
        for m in msgs:
            if self.rng.random() < self.loss:
                self.dropped += 1
            else:
                kept.append(m)
        return kept

    def run(self, dt: float = 0.01, max_s: float = 300.0) -> float:
        inbox = self._to_gcs(self._to_vehicle(self.last_sent))
        while self.h.clock.t < max_s:
            for m in inbox:
                if m.get_type() == "MISSION_ACK":
                    self.ack = m
                    return self.h.clock.t
                inbox = []
                inbox += self._to_gcs(self._to_vehicle(self.items[m.seq]))
                break
            else:
                inbox = []
            self.h.clock.t += dt
            self.h.out.clear()
            self.h.proto.poll()
            inbox += self._to_gcs(list(self.h.out))
            if self.h.clock.t - self.last_time >= 0.5:
                inbox += self._to_gcs(self._to_vehicle(self.last_sent))
        raise AssertionError("upload did not end")


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_upload_of_100_items_at_10_percent_loss(seed: int) -> None:
    h = Harness()
    old = circle_items()
    assert h.upload(old).type == M.MAV_MISSION_ACCEPTED
    items = [wp(i, north=0.5 * i, east=-0.25 * i, alt=2.0 + 0.01 * i) for i in range(100)]
    gcs = LossyGcs(h, items, loss=0.10, seed=seed)
    t = gcs.run()
    assert gcs.ack is not None and gcs.ack.type == M.MAV_MISSION_ACCEPTED
    assert gcs.dropped > 10  # the link really lost packets
    assert len(h.store.items) == 100
    for got, sent in zip(h.store.items, items):
        assert repr(got) == repr(item_from_int(wire(sent)))  # repr: NaN equals NaN
    print(f"100 items at 10 % loss (seed {seed}): {t:.2f} s, {gcs.dropped} packets dropped")
    assert t < 30.0


# --- feasibility (autopilot/vehicle/feasibility.py, PX4's MissionFeasibilityChecker) -----------

def _refused(h: Harness, items: list[M.MAVLink_mission_item_int_message], result: int, text: str) -> None:
    """The upload of `items` is refused with `result` and a STATUSTEXT starting with `text`, and
    the mission stored before (the paper's circle) is intact."""
    assert h.upload(circle_items()).type == M.MAV_MISSION_ACCEPTED
    before = h.store.items
    h.texts.clear()
    for i, m in enumerate(items):
        m.seq = i
    ack = h.upload(items)
    assert ack.type == result, (ack.type, result, h.texts)
    assert h.store.items == before and h.proto.upload is None
    assert any(t.startswith(text) for t in h.texts), h.texts


def takeoff(seq: int, alt: float = 2.0, frame: int = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
            ) -> M.MAVLink_mission_item_int_message:
    return M.MAVLink_mission_item_int_message(1, 1, seq, frame, M.MAV_CMD_NAV_TAKEOFF, 0, 1, 0, 0, 0, math.nan,
                                              0, 0, alt, 0)


@pytest.mark.parametrize("below", [
    wp(1, alt=-0.5),                                                           # relative frame
    wp(1, alt=DEFAULT_HOME.alt_m - 1.0, frame=M.MAV_FRAME_GLOBAL_INT),          # AMSL below home
    M.MAVLink_mission_item_int_message(1, 1, 1, M.MAV_FRAME_LOCAL_NED, MAV_CMD_OCTO_STEP, 0, 1, 1.0, 0, 0, 0,
                                       10000, 0, 0.5, 0),                     # local z down 0.5 m
])
def test_an_item_below_home_is_refused(below: M.MAVLink_mission_item_int_message) -> None:
    """It was accepted down to 100 m below home; the ground here is the plane at home's altitude."""
    _refused(Harness(), [takeoff(0), below], M.MAV_MISSION_INVALID_PARAM7, "Mission rejected: item 1 below home")


def test_an_item_at_ground_level_after_a_takeoff_and_landings_are_not_below_home() -> None:
    h = Harness()
    land = M.MAVLink_mission_item_int_message(1, 1, 2, M.MAV_FRAME_GLOBAL_INT, M.MAV_CMD_NAV_LAND, 0, 1, 0, 0, 0,
                                              math.nan, 0, 0, -50.0, 0)  # z of NAV_LAND is not flown
    assert h.upload([takeoff(0), wp(1, alt=0.0), land]).type == M.MAV_MISSION_ACCEPTED


def test_the_first_waypoint_farther_than_mis_dist_1wp_is_refused_later_ones_are_not() -> None:
    h = Harness()
    assert h.settings.first_waypoint_max_m == 100.0
    far = wp(0, north=150.0, alt=3.0)
    _refused(h, [far], M.MAV_MISSION_INVALID_PARAM5_X, "First waypoint too far away: 150m, 100 max")
    assert h.upload([wp(0), wp(1, north=150.0)]).type == M.MAV_MISSION_ACCEPTED  # only the first counts (PX4)
    assert h.upload([takeoff(0), wp(1, north=150.0)]).type == M.MAV_MISSION_ACCEPTED  # a takeoff here is the first
    h.settings.first_waypoint_max_m = 0.0  # off
    far.seq = 0
    assert h.upload([far]).type == M.MAV_MISSION_ACCEPTED


def test_a_mission_that_would_not_leave_the_ground_is_refused_on_the_ground() -> None:
    h = Harness()
    needed = h.settings.acceptance_radius + 0.15
    _refused(h, [wp(0, alt=needed - 0.05)], M.MAV_MISSION_INVALID_PARAM7, "Mission rejected: item 0 at 0.20 m")
    assert "First item must climb to 0.25 m: add NAV_TAKEOFF" in h.texts
    _refused(h, [takeoff(0, alt=0.1)], M.MAV_MISSION_INVALID_PARAM7, "Mission rejected: item 0 at 0.10 m")
    loiter_here = M.MAVLink_mission_item_int_message(1, 1, 0, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                                     M.MAV_CMD_NAV_LOITER_TIME, 0, 1, 5.0, 0, 0, 0, 0, 0, math.nan, 0)
    _refused(h, [loiter_here], M.MAV_MISSION_INVALID_PARAM7, "Mission rejected: item 0 at 0.00 m")
    land = M.MAVLink_mission_item_int_message(1, 1, 0, M.MAV_FRAME_MISSION, M.MAV_CMD_NAV_LAND, 0, 1, 0, 0, 0,
                                              math.nan, 0, 0, 0.0, 0)
    _refused(h, [land], M.MAV_MISSION_INVALID, "Mission rejected: starts with landing")
    speed = M.MAVLink_mission_item_int_message(1, 1, 0, M.MAV_FRAME_MISSION, M.MAV_CMD_DO_CHANGE_SPEED, 0, 1,
                                               1.0, 2.0, -1.0, 0, 0, 0, 0.0, 0)
    ok = [speed, wp(1, alt=needed + 0.01)]  # DO_CHANGE_SPEED first is not flown; the waypoint climbs enough
    ok[1].seq = 1
    assert h.upload(ok).type == M.MAV_MISSION_ACCEPTED
    assert Harness(landed=False).upload([land]).type == M.MAV_MISSION_ACCEPTED  # in the air: a landing is fine


def test_a_home_row_then_a_takeoff_is_flown_as_mavproxy_uploads_ardupilot_style_files() -> None:
    """A standard WPL (home line, NAV_TAKEOFF, ...) through MAVProxy: item 0 is a waypoint on the
    ground at home, reached where the vehicle stands; the takeoff after it climbs."""
    home_row = wp(0, north=0.0, east=0.0, alt=DEFAULT_HOME.alt_m, frame=M.MAV_FRAME_GLOBAL_INT)
    assert Harness().upload([home_row, takeoff(1), wp(2)]).type == M.MAV_MISSION_ACCEPTED
    h = Harness()
    _refused(h, [home_row, takeoff(1, alt=0.1)], M.MAV_MISSION_INVALID_PARAM7, "Mission rejected: item 1 at 0.10 m")


def _as_mavproxy_uploads(path) -> list[M.MAVLink_mission_item_int_message]:
    """What MAVProxy's `wp load` sends for a WPL file: every line an item (the home line too),
    x/y scaled by its has_location rule (gcs_tools.mission_files' `mavproxy` reading)."""
    from gcs_tools import mission_files as mf
    return [it.to_message(1, 1) for it in mf.read_wpl(path, flavour="mavproxy", home_item="no").items]


@pytest.mark.parametrize("name", ["circle", "step"])
def test_octo_gcs_mission_files_through_mavproxy_wp_load_fly_or_are_refused_clearly(tmp_path, name: str) -> None:
    """The issue's case: MAVProxy uploaded the default file's home row as item 0, a NAV_WAYPOINT
    at ground level; the vehicle accepted it and sat armed on the ground at item 1/3. Now the
    default (spec) file is refused naming the home row, and the --flavour mavproxy file flies."""
    from gcs_tools import mission_files as mf
    from gcs_tools import missions as ms
    paper = ms.circle_mission() if name == "circle" else ms.step_mission()
    spec = mf.write_wpl(tmp_path / "spec.waypoints", paper)
    mavproxy = mf.write_wpl(tmp_path / "mavproxy.waypoints", paper, flavour="mavproxy")
    h = Harness()
    assert h.upload(_as_mavproxy_uploads(spec)).type == M.MAV_MISSION_INVALID_PARAM7
    assert h.texts[-3:] == ["Mission rejected: item 0 at 0.00 m, no takeoff",
                            "First item must climb to 0.25 m: add NAV_TAKEOFF",
                            "Item 0 is a home row? Use --flavour mavproxy"]
    assert h.store.items == ()
    assert h.upload(_as_mavproxy_uploads(mavproxy)).type == M.MAV_MISSION_ACCEPTED
    assert [i.command for i in h.store.items] == [p.command for p in paper]


def test_the_mavproxy_flavour_file_uploaded_as_mavproxy_does_flies_and_disarms(tmp_path) -> None:
    """The other half of "flies or is refused, never armed and stuck": through the link, armed
    and started as MAVProxy does (`arm throttle`, `long MISSION_START`)."""
    import time

    from autopilot.gcs.link import EndpointConfig, GcsLink
    from gcs_inprocess import InProcessVehicle
    from gcs_tools import mission_files as mf
    from gcs_tools import missions as ms
    v = InProcessVehicle(speedup=1e9)
    link = GcsLink(v.commander, [EndpointConfig("127.0.0.1", 0, "127.0.0.1", 9, 10.0)])
    v.link = link
    try:
        v.run(0.2)
        path = mf.write_wpl(tmp_path / "step.waypoints", ms.step_mission(hold_s=2.0), flavour="mavproxy")
        items = _as_mavproxy_uploads(path)
        link.dispatch(M.MAVLink_mission_count_message(1, 1, len(items), 0), GCS, time.monotonic())
        for item in items:
            link.dispatch(item, GCS, time.monotonic())
        assert len(v.commander.store.items) == 2
        for command in (M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_CMD_MISSION_START):
            link.dispatch(M.MAVLink_command_long_message(1, 1, command, 0, 1.0 if command == 400 else 0.0,
                                                         0, 0, 0, 0, 0, 0), GCS, time.monotonic())
        assert list(link.commands.acks)[-2:] == [(400, M.MAV_RESULT_ACCEPTED), (300, M.MAV_RESULT_ACCEPTED)]
        assert v.run_until(lambda: not v.commander.armed, 30.0)
        assert v.commander.mission_complete
        assert v.plant.measured().position_ned == pytest.approx([1.0, 1.0, 0.0], abs=0.05)
    finally:
        link.close()
