"""Link budget of the simulator link: the bytes per second its streams need against a serial line.

Frame sizes are MAVLink 2 worst case (10-byte header + full payload + 2-byte CRC, no
trailing-zero truncation, unsigned). A line carries baud / 10 bytes per second (8N1). The
streams are the simulator link's own (docs/SITL.md): in lockstep and in real time
the plant sends one state message per sensor step and the autopilot answers each (real
time: one HIL_ACTUATOR_CONTROLS per control period).
"""
from __future__ import annotations

from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from octo_core.protocol import HEARTBEAT_PERIOD_S
from sitl.sensors import ESC_RATE_HZ, GPS_RATE_HZ

MAVLINK2_OVERHEAD = 12
PAYLOAD = {
    "HEARTBEAT": mavlink.MAVLink_heartbeat_message.unpacker.size,
    "ODOMETRY": mavlink.MAVLink_odometry_message.unpacker.size,
    "HIL_STATE_QUATERNION": mavlink.MAVLink_hil_state_quaternion_message.unpacker.size,
    "HIL_SENSOR": mavlink.MAVLink_hil_sensor_message.unpacker.size,
    "HIL_GPS": mavlink.MAVLink_hil_gps_message.unpacker.size,
    "ESC_STATUS": 57,  # MAVLink common spec (pymavlink 2.4.50 lacks the message)
    "HIL_ACTUATOR_CONTROLS": mavlink.MAVLink_hil_actuator_controls_message.unpacker.size,
}
FIT_UTILISATION = 0.8  # leave 20 % of the line for bursts, retries and jitter
HEARTBEAT_HZ = 1.0 / HEARTBEAT_PERIOD_S


def frame_bytes(name: str) -> int:
    return MAVLINK2_OVERHEAD + PAYLOAD[name]


@dataclass(frozen=True)
class Direction:
    name: str
    streams: tuple[tuple[str, float], ...]  # (message, messages per second)

    @property
    def bytes_per_s(self) -> float:
        return sum(frame_bytes(m) * rate for m, rate in self.streams)


@dataclass(frozen=True)
class Budget:
    baud: int
    directions: tuple[Direction, ...]

    @property
    def line_bytes_per_s(self) -> float:
        return self.baud / 10.0

    def utilisation(self, d: Direction) -> float:
        return d.bytes_per_s / self.line_bytes_per_s

    @property
    def fits(self) -> bool:
        return all(self.utilisation(d) <= FIT_UTILISATION for d in self.directions)

    def report(self) -> str:
        lines = [f"link budget at {self.baud} baud ({self.line_bytes_per_s:,.0f} B/s each way, "
                 f"fits at <= {FIT_UTILISATION:.0%}):"]
        for d in self.directions:
            parts = ", ".join(f"{m} {rate:g}/s x {frame_bytes(m)} B" for m, rate in d.streams)
            lines.append(f"  {d.name}: {d.bytes_per_s:,.0f} B/s = {self.utilisation(d):.0%}  ({parts})")
        return "\n".join(lines)


def simulator_link(baud: int, sensor_rate_hz: float, control_rate_hz: float,
                   state_messages: tuple[str, ...] = ("ODOMETRY",), gps_rate_hz: float = GPS_RATE_HZ,
                   esc_rate_hz: float = ESC_RATE_HZ) -> Budget:
    """Budget of the simulator link with `state_messages` sent every sensor step.

    The autopilot answers every state message (lockstep) or sends one command per control
    period (real time), whichever is more.
    """
    down = [(m, sensor_rate_hz) for m in state_messages]
    # ESC_STATUS: two messages per ESC update (rotors 1-4, 5-8)
    down += [("HIL_GPS", gps_rate_hz), ("ESC_STATUS", 2 * esc_rate_hz), ("HEARTBEAT", HEARTBEAT_HZ)]
    up = [("HIL_ACTUATOR_CONTROLS", max(sensor_rate_hz, control_rate_hz)), ("HEARTBEAT", HEARTBEAT_HZ)]
    return Budget(baud, (Direction("plant -> autopilot", tuple((m, r) for m, r in down if r > 0)),
                         Direction("autopilot -> plant", tuple((m, r) for m, r in up if r > 0))))


def max_fitting_rate(baud: int, state_messages: tuple[str, ...] = ("ODOMETRY",),
                     gps_rate_hz: float = GPS_RATE_HZ, esc_rate_hz: float = ESC_RATE_HZ) -> float:
    """Largest sensor (= control) rate in Hz whose budget fits the line, 0 if none does."""
    line = baud / 10.0 * FIT_UTILISATION
    fixed_down = frame_bytes("HIL_GPS") * gps_rate_hz + frame_bytes("ESC_STATUS") * 2 * esc_rate_hz \
        + frame_bytes("HEARTBEAT") * HEARTBEAT_HZ
    per_hz_down = sum(frame_bytes(m) for m in state_messages)
    per_hz_up = frame_bytes("HIL_ACTUATOR_CONTROLS")
    rate_down = (line - fixed_down) / per_hz_down
    rate_up = (line - frame_bytes("HEARTBEAT") * HEARTBEAT_HZ) / per_hz_up
    return max(0.0, min(rate_down, rate_up))
