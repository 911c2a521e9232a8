"""Wire-level facts of the simulator link, shared by both ends (autopilot and octo-sitl).

Everything is MAVLink 2, common dialect (`pymavlink.dialects.v20.common`), plus one message
that dialect lacks: pymavlink 2.4.50 ships a common.xml without ESC_STATUS (id 291), which
the MAVLink common spec defines as

    ESC_STATUS (291): index uint8, time_usec uint64 (us), rpm int32[4] (rpm),
                      voltage float[4] (V), current float[4] (A); CRC extra 10, 57 bytes.

It is defined here from that spec, in the generated code's own shape, and registered with
the dialect's decoder (`register_esc_status`), so that rotor speeds travel in the spec's
own message. The plant sends two per step, index 0 (rotors 1-4) and index 4 (rotors 5-8).
"""
from __future__ import annotations

import math
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

MSG_ID_HEARTBEAT = mavlink.MAVLINK_MSG_ID_HEARTBEAT  # 0
MSG_ID_COMMAND_LONG = mavlink.MAVLINK_MSG_ID_COMMAND_LONG  # 76
MSG_ID_COMMAND_ACK = mavlink.MAVLINK_MSG_ID_COMMAND_ACK  # 77
MSG_ID_STATUSTEXT = mavlink.MAVLINK_MSG_ID_STATUSTEXT  # 253: the simulator's crash announcement
MSG_ID_HIL_ACTUATOR_CONTROLS = mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS  # 93
MSG_ID_HIL_SENSOR = mavlink.MAVLINK_MSG_ID_HIL_SENSOR  # 107
MSG_ID_HIL_GPS = mavlink.MAVLINK_MSG_ID_HIL_GPS  # 113
MSG_ID_HIL_STATE_QUATERNION = mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION  # 115
MSG_ID_EXTENDED_SYS_STATE = mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE  # 245
MSG_ID_ESC_STATUS = 291
MSG_ID_ODOMETRY = mavlink.MAVLINK_MSG_ID_ODOMETRY  # 331

# HIL_ACTUATOR_CONTROLS.mode: MAV_MODE_FLAG bits; armed = SAFETY_ARMED | CUSTOM_MODE_ENABLED
# (PX4 sends 1 | 128 when armed). flags bit 0 = HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP.
MODE_ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED | mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
FLAG_LOCKSTEP = mavlink.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP
N_CONTROLS = 16  # HIL_ACTUATOR_CONTROLS.controls is float[16]

# Identities on the simulator link. The autopilot is component 1 of system 1, as PX4 is;
# the simulator speaks as the vehicle's sensor suite (MAV_COMP_ID_IMU) of the same system.
AUTOPILOT_SYSID = 1
AUTOPILOT_COMPID = mavlink.MAV_COMP_ID_AUTOPILOT1
SIM_SYSID = 1
SIM_COMPID = mavlink.MAV_COMP_ID_IMU

RAD_S_PER_RPM = 2.0 * math.pi / 60.0


class MAVLink_esc_status_message(mavlink.MAVLink_message):
    """ESC_STATUS (291): ESC telemetry for four ESCs starting at `index` (MAVLink common spec)."""

    id = MSG_ID_ESC_STATUS
    msgname = "ESC_STATUS"
    fieldnames = ["index", "time_usec", "rpm", "voltage", "current"]
    ordered_fieldnames = ["time_usec", "rpm", "voltage", "current", "index"]
    fieldtypes = ["uint8_t", "uint64_t", "int32_t", "float", "float"]
    fielddisplays_by_name: dict[str, str] = {}
    fieldenums_by_name: dict[str, str] = {}
    fieldunits_by_name: dict[str, str] = {"time_usec": "us", "rpm": "rpm", "voltage": "V", "current": "A"}
    native_format = bytearray(b"<QiffB")
    orders = [4, 0, 1, 2, 3]
    lengths = [1, 4, 4, 4, 1]
    array_lengths = [0, 4, 4, 4, 0]  # wire order, as pymavlink's generated classes have it
    crc_extra = 10
    unpacker = struct.Struct("<Q4i4f4fB")
    instance_field = None
    instance_offset = -1

    def __init__(self, index: int, time_usec: int, rpm: Sequence[int], voltage: Sequence[float],
                 current: Sequence[float]) -> None:
        mavlink.MAVLink_message.__init__(self, MSG_ID_ESC_STATUS, self.msgname)
        self._fieldnames = self.fieldnames
        self._instance_field = self.instance_field
        self._instance_offset = self.instance_offset
        self.index = index
        self.time_usec = time_usec
        self.rpm = rpm
        self.voltage = voltage
        self.current = current

    def pack(self, mav: mavlink.MAVLink, force_mavlink1: bool = False) -> bytes:
        return self._pack(mav, self.crc_extra,
                          self.unpacker.pack(self.time_usec, *self.rpm[:4], *self.voltage[:4],
                                             *self.current[:4], self.index),
                          force_mavlink1=force_mavlink1)


ESCS_PER_ESC_STATUS = 4


def esc_status_messages(rotor_speeds: np.ndarray, time_usec: int) -> list[MAVLink_esc_status_message]:
    """ESC_STATUS (291) messages for all rotors, four per message (index 0, 4, ...), speeds in rpm;
    voltage and current are not modelled (0). The simulator's ESC telemetry and the autopilot's
    report to the ground station are both these messages."""
    rpm = rpm_from_rad_s(rotor_speeds)
    zeros = [0.0] * ESCS_PER_ESC_STATUS
    out = []
    for index in range(0, len(rpm), ESCS_PER_ESC_STATUS):
        chunk = rpm[index:index + ESCS_PER_ESC_STATUS]
        chunk += [0] * (ESCS_PER_ESC_STATUS - len(chunk))
        out.append(MAVLink_esc_status_message(index, time_usec, chunk, zeros, zeros))
    return out


def register_esc_status() -> None:
    """Make the common dialect's decoder know ESC_STATUS (idempotent; a no-op once pymavlink has it)."""
    mavlink.mavlink_map.setdefault(MSG_ID_ESC_STATUS, MAVLink_esc_status_message)


register_esc_status()


@dataclass(frozen=True)
class _DecodePlan:
    """How one message type's payload tuple maps onto its constructor's arguments, worked out once.

    pymavlink's generic `decode` recomputes this for every message it decodes (an offset sum
    per array field), which made it about half of the lockstep exchange's decoding time.
    """

    msg_class: type[mavlink.MAVLink_message]
    unpacker: struct.Struct
    crc_extra: int
    fields: tuple[tuple[int, int, bool], ...]  # per constructor argument: (first tuple index, array length, is text)

    @classmethod
    def of(cls, msg_class: type[mavlink.MAVLink_message]) -> _DecodePlan:
        lengths, fields = msg_class.lengths, []
        for i, order in enumerate(msg_class.orders):
            is_text = msg_class.fieldtypes[i] == "char"
            fields.append((sum(lengths[:order]), 1 if is_text else lengths[order], is_text))
        return cls(msg_class, msg_class.unpacker, msg_class.crc_extra, tuple(fields))


class LinkCodec(mavlink.MAVLink):
    """pymavlink's MAVLink 2 codec with a faster `decode` for unsigned MAVLink 2 frames.

    Same checks (length, CRC with CRC_EXTRA), same message objects (fields, `_header`,
    `_msgbuf`, `_payload`, `_crc`) as pymavlink's own decode: tests compare the two on every
    message type of the dialect. Anything else (MAVLink 1, signed frames, signing enabled,
    unknown ids, a frame that fails a check) goes to pymavlink's decode, which raises its
    own errors; framing (`parse_char`) is pymavlink's throughout.
    """

    _plans: dict[int, _DecodePlan] = {}

    def decode(self, msgbuf: bytearray) -> mavlink.MAVLink_message:
        if (msgbuf[0] != mavlink.PROTOCOL_MARKER_V2 or msgbuf[2] != 0 or mavlink.mcrf4xx is None
                or self.signing.secret_key is not None or len(msgbuf) != msgbuf[1] + 12):
            return super().decode(msgbuf)
        msg_id = msgbuf[7] | msgbuf[8] << 8 | msgbuf[9] << 16
        plan = self._plans.get(msg_id)
        if plan is None:
            msg_class = mavlink.mavlink_map.get(msg_id)
            if msg_class is None:
                return super().decode(msgbuf)
            plan = self._plans[msg_id] = _DecodePlan.of(msg_class)
        crc = msgbuf[-2] | msgbuf[-1] << 8
        if mavlink.mcrf4xx(bytes(msgbuf[1:-2]) + bytes((plan.crc_extra,)), 0xFFFF) != crc:
            return super().decode(msgbuf)  # raises pymavlink's CRC error
        payload = bytes(msgbuf[10:-2])
        size = plan.unpacker.size
        if len(payload) < size:  # MAVLink 2 trims trailing zero bytes
            payload += bytes(size - len(payload))
        t = plan.unpacker.unpack_from(payload)
        args: list[Any] = [t[i] if n == 1 else list(t[i:i + n]) for i, n, _ in plan.fields]
        for j, (_, _, is_text) in enumerate(plan.fields):
            if is_text:
                args[j] = args[j].rstrip(b"\x00")
        m = plan.msg_class(*args)
        m._signed = False
        m._msgbuf = msgbuf
        m._payload = msgbuf[6:-2]
        m._crc = crc
        m._header = mavlink.MAVLink_header(msg_id, 0, msgbuf[3], msgbuf[1], msgbuf[4], msgbuf[5], msgbuf[6])
        return m


def new_codec(src_system: int, src_component: int) -> mavlink.MAVLink:
    """A MAVLink 2 encoder/decoder that reports bad bytes as MAVLink_bad_data instead of raising."""
    mav = LinkCodec(None, srcSystem=src_system, srcComponent=src_component)
    mav.robust_parsing = True
    return mav


def encode(mav: mavlink.MAVLink, msg: mavlink.MAVLink_message) -> bytes:
    """Pack one message with the codec's sequence number (and advance it, as MAVLink.send does)."""
    buf = msg.pack(mav)
    mav.seq = (mav.seq + 1) % 256
    mav.total_packets_sent += 1
    mav.total_bytes_sent += len(buf)
    return buf


def rpm_from_rad_s(omega: np.ndarray) -> list[int]:
    """Rotor speeds (rad/s) as ESC_STATUS rpm (int32, rounded; our rotors never reverse, so >= 0)."""
    return [int(round(float(w) / RAD_S_PER_RPM)) for w in omega]


def rad_s_from_rpm(rpm: Sequence[int]) -> np.ndarray:
    """ESC_STATUS rpm back to rad/s (magnitude: the spec's negative rpm means reverse rotation)."""
    return np.abs(np.asarray(rpm, dtype=float)) * RAD_S_PER_RPM


def esc_quantized(omega: np.ndarray) -> np.ndarray:
    """The rotor speeds (rad/s) as they come back from an ESC_STATUS: rad_s_from_rpm(rpm_from_rad_s(ω)),
    vectorised (np.rint rounds half to even as round() does, so the two agree exactly)."""
    return np.abs(np.rint(np.asarray(omega, dtype=float) / RAD_S_PER_RPM)) * RAD_S_PER_RPM


def time_usec_from_seconds(t: float) -> int:
    """Simulated time (s) as an integer MAVLink time_usec."""
    return int(round(t * 1e6))


def seconds_from_time_usec(time_usec: int) -> float:
    """MAVLink time_usec as seconds (division, so that 2000 us is exactly the double 0.002)."""
    return time_usec / 1e6
