"""The simulator link's messages: units and frames round-trip, bad input is counted and ignored."""
from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from autopilot.sim_link import StateDecoder, actuator_controls
from octo_core.byte_links import ByteLink
from octo_core.frames import rotation_matrix
from octo_core.geodesy import LocalTangentPlane
from octo_core.sim_link_messages import (
    FLAG_LOCKSTEP,
    MODE_ARMED,
    MSG_ID_ESC_STATUS,
    MAVLink_esc_status_message,
    encode,
    esc_quantized,
    esc_status_messages,
    new_codec,
    rad_s_from_rpm,
    rpm_from_rad_s,
)
from octo_core.state import VehicleState, quaternion_from_euler
from octo_core.transport import MavlinkPort
from sitl import hil_messages as hil
from sitl.hil_messages import ActuatorDecoder

LTP = LocalTangentPlane()


def wire(*msgs: mavlink.MAVLink_message) -> list[mavlink.MAVLink_message]:
    """Encode with the simulator's identity, decode as the autopilot does."""
    tx, rx = new_codec(1, 200), new_codec(1, 1)
    return rx.parse_buffer(b"".join(encode(tx, m) for m in msgs)) or []


def flying_state() -> VehicleState:
    return VehicleState(
        t=1.234, position_ned=np.array([12.345678, -3.210987, -5.4321]),
        velocity_ned=np.array([1.5, -0.75, 0.33]),
        quaternion=quaternion_from_euler(np.array([0.2, -0.15, 2.5])),
        body_rates=np.array([0.3, -0.2, 0.1]), accel_body=np.array([0.5, -0.2, -9.9]),
        rotor_speeds=np.array([300.0, 310.0, 320.5, 330.0, 340.0, 350.0, 360.0, 370.0]), landed=False)


def packed(s: VehicleState) -> np.ndarray:
    return np.concatenate((s.position_ned, s.velocity_ned, s.quaternion, s.body_rates))


def test_esc_status_matches_the_spec_definition():
    # CRC extra as mavgen computes it (message_checksum) from the spec's field list.
    crc = mavlink.x25crc()
    crc.accumulate("ESC_STATUS ")
    for ftype, name, n in (("uint64_t", "time_usec", 0), ("int32_t", "rpm", 4), ("float", "voltage", 4),
                           ("float", "current", 4), ("uint8_t", "index", 0)):
        crc.accumulate(ftype + " ")
        crc.accumulate(name + " ")
        if n:
            crc.accumulate([n])
    assert (crc.crc & 0xFF) ^ (crc.crc >> 8) == MAVLink_esc_status_message.crc_extra == 10
    assert MAVLink_esc_status_message.unpacker.size == 57
    assert mavlink.mavlink_map[MSG_ID_ESC_STATUS] is MAVLink_esc_status_message
    [back] = wire(MAVLink_esc_status_message(4, 123456, [1, -2, 3, 40000], [11.1, 0, 0, 0], [0, 2.5, 0, 0]))
    assert (back.index, back.time_usec, back.rpm) == (4, 123456, [1, -2, 3, 40000])
    assert back.voltage[0] == pytest.approx(11.1, rel=1e-6) and back.current[1] == 2.5


def test_state_round_trips_through_odometry_within_float32():
    s = flying_state()
    msgs = wire(*esc_status_messages(s.rotor_speeds, 1_234_000), hil.extended_sys_state(False),
                hil.odometry(packed(s), 1_234_000))
    dec = StateDecoder(LTP, 8)
    samples = [x for x in (dec.handle(m) for m in msgs) if x is not None]
    [sample] = samples
    got = sample.state
    assert sample.source == "ODOMETRY" and sample.time_usec == 1_234_000 and got.t == 1.234
    f32 = np.finfo(np.float32).eps
    np.testing.assert_allclose(got.position_ned, s.position_ned, rtol=f32, atol=0)
    np.testing.assert_allclose(got.velocity_ned, s.velocity_ned, atol=4 * f32 * 2)
    np.testing.assert_allclose(got.quaternion, s.quaternion, atol=2 * f32)
    np.testing.assert_allclose(got.body_rates, s.body_rates, rtol=f32)
    np.testing.assert_allclose(got.rotor_speeds, s.rotor_speeds, atol=2 * math.pi / 60 / 2 + 1e-9)  # rpm rounding
    assert got.landed is False


def test_odometry_twist_is_in_the_body_frame():
    s = flying_state()
    [msg] = wire(hil.odometry(packed(s), 0))
    assert (msg.frame_id, msg.child_frame_id) == (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD)
    v_body = rotation_matrix(s.quaternion).T @ s.velocity_ned
    np.testing.assert_allclose([msg.vx, msg.vy, msg.vz], v_body, rtol=1e-6)
    assert math.isnan(msg.pose_covariance[0]) and math.isnan(msg.velocity_covariance[0])  # unknown, per spec


def test_odometry_with_ned_twist_and_unknown_frames():
    s = flying_state()
    dec = StateDecoder(LTP, 8)
    ned = mavlink.MAVLink_odometry_message(
        1000, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_NED, *s.position_ned, list(s.quaternion),
        *s.velocity_ned, *s.body_rates, [math.nan] * 21, [math.nan] * 21, 0, 0, 0)
    [m] = wire(ned)
    np.testing.assert_allclose(dec.handle(m).state.velocity_ned, s.velocity_ned, rtol=1e-6)
    bad = mavlink.MAVLink_odometry_message(
        2000, mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_BODY_FRD, *s.position_ned, list(s.quaternion),
        *s.velocity_ned, *s.body_rates, [math.nan] * 21, [math.nan] * 21, 0, 0, 0)
    [m] = wire(bad)
    sample = dec.handle(m)
    assert sample.state is None and sample.rejected == "frame" and dec.counters.rejected_frame == 1


def test_state_round_trips_through_hil_state_quaternion_within_its_quantisation():
    s = flying_state()
    [m] = wire(hil.hil_state_quaternion(s, 5_000_000, LTP))
    assert m.ind_airspeed == round(100 * np.linalg.norm(s.velocity_ned))
    assert m.zacc == round(-9.9 / 9.80665 * 1000)  # specific force in mG
    got = StateDecoder(LTP, 8).handle(m)
    assert got.source == "HIL_STATE_QUATERNION" and got.time_usec == 5_000_000
    np.testing.assert_allclose(got.state.position_ned[:2], s.position_ned[:2], atol=0.012)  # 1e-7 deg ~ 1.1 cm
    assert got.state.position_ned[2] == pytest.approx(s.position_ned[2], abs=0.001)  # mm
    np.testing.assert_allclose(got.state.velocity_ned, s.velocity_ned, atol=0.005)  # cm/s
    np.testing.assert_allclose(got.state.body_rates, s.body_rates, rtol=1e-6)


def test_rates_are_body_rates_consistent_with_the_quaternion_derivative():
    """q̇ = ½ q ⊗ (0, ω_body): the rates sent must be body FRD rates, as the quaternion moves."""
    omega = np.array([0.4, -0.3, 0.8])
    q0 = quaternion_from_euler(np.array([0.1, 0.2, 0.3]))

    def q_at(t: float) -> np.ndarray:  # constant body rate: q(t) = q0 ⊗ exp(ω t / 2)
        a = np.linalg.norm(omega) * t / 2
        e = np.concatenate(([math.cos(a)], math.sin(a) * omega / np.linalg.norm(omega)))
        w0, x0, y0, z0 = q0
        w1, x1, y1, z1 = e
        return np.array([w0 * w1 - x0 * x1 - y0 * y1 - z0 * z1, w0 * x1 + x0 * w1 + y0 * z1 - z0 * y1,
                         w0 * y1 - x0 * z1 + y0 * w1 + z0 * x1, w0 * z1 + x0 * y1 - y0 * x1 + z0 * w1])

    dec = StateDecoder(LTP, 8)
    dt = 0.002
    states = []
    for k, t in enumerate((0.0, dt)):
        s = VehicleState(quaternion=q_at(t), body_rates=omega)
        [m] = wire(hil.odometry(packed(s), k * 2000))
        states.append(dec.handle(m).state)
    q_a, q_b = states[0].quaternion, states[1].quaternion
    w, x, y, z = q_a
    # ω_body = 2 q* ⊗ q̇ (vector part)
    qdot = (q_b - q_a) / dt
    conj = np.array([w, -x, -y, -z])
    prod = np.array([conj[0] * qdot[0] - conj[1] * qdot[1] - conj[2] * qdot[2] - conj[3] * qdot[3],
                     conj[0] * qdot[1] + conj[1] * qdot[0] + conj[2] * qdot[3] - conj[3] * qdot[2],
                     conj[0] * qdot[2] - conj[1] * qdot[3] + conj[2] * qdot[0] + conj[3] * qdot[1],
                     conj[0] * qdot[3] + conj[1] * qdot[2] - conj[2] * qdot[1] + conj[3] * qdot[0]])
    np.testing.assert_allclose(2 * prod[1:], states[0].body_rates, atol=2e-3)


def test_decoder_rejects_and_counts_bad_states():
    s = flying_state()
    dec = StateDecoder(LTP, 8)
    cases = {
        "nonfinite": packed(s) * np.r_[np.nan, np.ones(12)],
        "implausible": np.r_[s.position_ned, s.velocity_ned, 2 * s.quaternion, s.body_rates],
    }
    t = 10_000
    for kind, x in cases.items():
        [m] = wire(hil.odometry(x, t))
        sample = dec.handle(m)
        assert sample.state is None and sample.rejected == kind
        t += 2000
    fast = packed(s).copy()
    fast[3] = 500.0  # m/s
    [m] = wire(hil.odometry(fast, t))
    assert dec.handle(m).rejected == "implausible"
    assert dec.counters.rejected_nonfinite == 1 and dec.counters.rejected_implausible == 2
    assert dec.counters.accepted == 0


def test_decoder_time_order_duplicates_and_source_choice():
    s = flying_state()
    dec = StateDecoder(LTP, 8)
    [odo1, hsq1] = wire(hil.odometry(packed(s), 4000), hil.hil_state_quaternion(s, 4000, LTP))
    first = dec.handle(odo1)
    assert not first.duplicate and dec.handle(hsq1) is None  # HIL_STATE_QUATERNION is secondary
    again = dec.handle(odo1)
    assert again.duplicate and again.state is not None and dec.counters.duplicates == 1
    [old] = wire(hil.odometry(packed(s), 2000))
    assert dec.handle(old).rejected == "stale"
    # No ODOMETRY for more than 100 ms of simulated time: HIL_STATE_QUATERNION takes over.
    [hsq2] = wire(hil.hil_state_quaternion(s, 4000 + 200_000, LTP))
    assert dec.handle(hsq2).source == "HIL_STATE_QUATERNION"


def test_ground_contact_and_rotor_speeds_ride_along():
    dec = StateDecoder(LTP, 8)
    w = np.arange(8) * 50.0
    for m in wire(*esc_status_messages(w, 0), hil.extended_sys_state(True)):
        assert dec.handle(m) is None
    [m] = wire(hil.odometry(packed(VehicleState()), 0))
    st = dec.handle(m).state
    assert st.landed is True
    np.testing.assert_allclose(st.rotor_speeds, rad_s_from_rpm(rpm_from_rad_s(w)))


def test_the_in_process_esc_quantisation_is_the_wire_s_exactly():
    """esc_quantized (the in-process runners' ESC reports) equals rpm and back, halves included."""
    rng = np.random.default_rng(3)
    rpm_step = rad_s_from_rpm([1])[0]
    for _ in range(200):
        w = rng.uniform(0.0, 600.0, 8)
        w[:4] = (np.round(w[:4] / rpm_step) + 0.5) * rpm_step  # on the halves, where rounding rules differ
        np.testing.assert_array_equal(esc_quantized(w), rad_s_from_rpm(rpm_from_rad_s(w)))


def test_actuator_controls_encoding():
    m = actuator_controls(42, np.full(8, 0.5), armed=True, lockstep=True)
    [back] = wire(m)
    assert back.time_usec == 42 and back.mode == MODE_ARMED == 129 and back.flags == FLAG_LOCKSTEP
    assert back.controls[:8] == [0.5] * 8 and back.controls[8:] == [0.0] * 8
    [off] = wire(actuator_controls(43, np.full(8, 0.5), armed=False, lockstep=False))
    assert off.mode == 0 and off.flags == 0 and off.controls == [0.0] * 16


def test_actuator_decoder_never_passes_bad_controls():
    dec = ActuatorDecoder(8)

    def msg(u, mode=MODE_ARMED):
        return mavlink.MAVLink_hil_actuator_controls_message(7, list(u) + [0.0] * (16 - len(u)), mode, FLAG_LOCKSTEP)

    good = dec.decode(msg([0.3] * 8))
    assert good.valid and good.armed and good.lockstep and np.all(good.motors == 0.3)
    for bad in ([math.nan] + [0.3] * 7, [0.3] * 7 + [math.inf], [1.5] + [0.3] * 7, [-0.2] * 8):
        cmd = dec.decode(msg(bad))
        assert not cmd.valid and np.all(cmd.motors == 0.3)
    assert (dec.rejected_nonfinite, dec.rejected_range) == (2, 2)
    edge = dec.decode(msg([1.005, -0.005] + [0.5] * 6))
    assert edge.valid and edge.motors[0] == 1.0 and edge.motors[1] == 0.0
    off = dec.decode(msg([math.nan] * 8, mode=0))
    assert off.valid and not off.armed and np.all(off.motors == 0.0)


class _Bytes(ByteLink):
    """A ByteLink fed from a test."""

    def __init__(self) -> None:
        self.chunks: list[bytes] = []

    def filenos(self) -> list[int]:
        return []

    def read(self) -> bytes:
        return self.chunks.pop(0) if self.chunks else b""

    def write(self, data: bytes) -> bool:
        return True

    @property
    def connected(self) -> bool:
        return True

    def close(self) -> None:
        pass


def test_port_counts_garbage_bad_crc_and_unknown_messages_and_keeps_going():
    tx = new_codec(1, 200)
    good = encode(tx, mavlink.MAVLink_heartbeat_message(0, 8, 0, 0, 4, 3))
    corrupt = bytearray(encode(tx, mavlink.MAVLink_heartbeat_message(0, 8, 0, 0, 4, 3)))
    corrupt[-1] ^= 0xFF
    # A well-formed MAVLink 2 frame of message id 0x123456, which nobody defines.
    body = struct.pack("<BBBBBBBHB", 0xFD, 2, 0, 0, 9, 1, 1, 0x3456, 0x12) + b"\x01\x02"
    crc = mavlink.x25crc(body[1:])
    unknown = body + struct.pack("<H", crc.crc)
    link = _Bytes()
    link.chunks = [b"hello, not mavlink" + good + bytes(corrupt) + unknown + good]
    port = MavlinkPort(link, 1, 1)
    msgs = port.receive(0.0)
    assert [m.get_type() for m in msgs] == ["HEARTBEAT", "HEARTBEAT"]
    c = port.counters
    assert (c.garbage_bytes, c.bad_crc, c.unknown, c.messages_in) == (18, 1, 1, 2)
