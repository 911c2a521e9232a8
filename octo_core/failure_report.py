"""How the GCS link reports rotor failures, shared by the autopilot and the ground tools.

ESC_INFO (290) is defined here from the MAVLink common spec, which pymavlink 2.4.50's
common.xml lacks (as it lacks ESC_STATUS, octo_core.sim_link_messages), in the generated
code's own shape, and registered with the dialect's decoder on import:

    ESC_INFO (290): index uint8, time_usec uint64 (us), counter uint16, count uint8,
                    connection_type uint8 (ESC_CONNECTION_TYPE), info uint8 (online bitmask),
                    failure_flags uint16[4] (ESC_FAILURE_FLAGS), error_count uint32[4],
                    temperature int16[4] (cdegC, INT16_MAX: not supplied); CRC extra 251, 46 bytes.

The rotor-health monitor's fault kinds map onto ESC_FAILURE_FLAGS by the spec's meanings
(`KIND_FAILURE_FLAGS`, docs/DESIGN.md §11.2): `stuck` is MOTOR_STUCK; `off`, `slow`,
`mismatch` and `efficiency` name no over-current, over-voltage, over-temperature or
over-RPM condition and no out-of-bounds command (INCONSISTENT_CMD's meaning), so they are
GENERIC. The kind itself travels in the STATUSTEXT "Motor N failure: KIND".

The failure reaction in force travels as NAMED_VALUE_FLOAT `FAIL_ACT`: 0 none, otherwise
1 + its index in FAILURE_REACTIONS, UNKNOWN_REACTION_CODE for a name outside it.
"""
from __future__ import annotations

import re
import struct
from collections.abc import Sequence

from pymavlink.dialects.v20 import common as mavlink

from octo_core.sim_link_messages import ESCS_PER_ESC_STATUS, register_esc_status

MSG_ID_ESC_INFO = 290
ESCS_PER_MESSAGE = ESCS_PER_ESC_STATUS  # ESC_INFO carries four ESCs from `index`, as ESC_STATUS does
TEMPERATURE_NOT_SUPPLIED = 32767  # INT16_MAX

# ESC_CONNECTION_TYPE: the simulated ESCs report telemetry on a bus, as serial ESCs do.
ESC_CONNECTION_TYPE_SERIAL = 1

# ESC_FAILURE_FLAGS (MAVLink common).
ESC_FAILURE_NONE = 0
ESC_FAILURE_OVER_CURRENT = 1
ESC_FAILURE_OVER_VOLTAGE = 2
ESC_FAILURE_OVER_TEMPERATURE = 4
ESC_FAILURE_OVER_RPM = 8
ESC_FAILURE_INCONSISTENT_CMD = 16
ESC_FAILURE_MOTOR_STUCK = 32
ESC_FAILURE_GENERIC = 64
ESC_FAILURE_NAMES = {ESC_FAILURE_OVER_CURRENT: "over_current", ESC_FAILURE_OVER_VOLTAGE: "over_voltage",
                     ESC_FAILURE_OVER_TEMPERATURE: "over_temperature", ESC_FAILURE_OVER_RPM: "over_rpm",
                     ESC_FAILURE_INCONSISTENT_CMD: "inconsistent_cmd", ESC_FAILURE_MOTOR_STUCK: "motor_stuck",
                     ESC_FAILURE_GENERIC: "generic"}

KIND_FAILURE_FLAGS = {"stuck": ESC_FAILURE_MOTOR_STUCK, "off": ESC_FAILURE_GENERIC, "slow": ESC_FAILURE_GENERIC,
                      "mismatch": ESC_FAILURE_GENERIC, "efficiency": ESC_FAILURE_GENERIC}

FAILURE_REACTIONS = ("continue", "hold", "rtl", "land", "emergency_descent")  # Commander.failure_reaction's names
FAIL_ACT_NAME = "FAIL_ACT"
UNKNOWN_REACTION_CODE = 255

# The Commander's STATUSTEXTs (autopilot.vehicle.commander.rotor_health_changed), read from
# their start: the kind is the word after "failure: ", whatever may follow it.
MOTOR_FAILED_TEXT = re.compile(r"Motor (\d+) failure: (\w+)")
MOTOR_HEALTHY_TEXT = re.compile(r"Motor (\d+) healthy again")


def failure_flags(kind: str) -> int:
    """ESC_FAILURE_FLAGS of a fault kind (GENERIC for a kind this table does not know)."""
    return KIND_FAILURE_FLAGS.get(kind, ESC_FAILURE_GENERIC)


def kind_from_flags(flags: int) -> str:
    """The kind a ground station can tell from ESC_FAILURE_FLAGS alone ("stuck", else "failed")."""
    return "stuck" if flags & ESC_FAILURE_MOTOR_STUCK else "failed"


def reaction_code(reaction: str | None) -> int:
    """FAIL_ACT's value of a reaction name (None: 0)."""
    if reaction is None:
        return 0
    return FAILURE_REACTIONS.index(reaction) + 1 if reaction in FAILURE_REACTIONS else UNKNOWN_REACTION_CODE


def reaction_name(code: int) -> str | None:
    """The reaction name of a FAIL_ACT value (0: None; outside the table: "unknown")."""
    if code == 0:
        return None
    return FAILURE_REACTIONS[code - 1] if 1 <= code <= len(FAILURE_REACTIONS) else "unknown"


class MAVLink_esc_info_message(mavlink.MAVLink_message):
    """ESC_INFO (290): ESC information for four ESCs starting at `index` (MAVLink common spec)."""

    id = MSG_ID_ESC_INFO
    msgname = "ESC_INFO"
    fieldnames = ["index", "time_usec", "counter", "count", "connection_type", "info", "failure_flags",
                  "error_count", "temperature"]
    ordered_fieldnames = ["time_usec", "error_count", "counter", "failure_flags", "temperature", "index", "count",
                          "connection_type", "info"]
    fieldtypes = ["uint8_t", "uint64_t", "uint16_t", "uint8_t", "uint8_t", "uint8_t", "uint16_t", "uint32_t",
                  "int16_t"]
    fielddisplays_by_name: dict[str, str] = {"info": "bitmask", "failure_flags": "bitmask"}
    fieldenums_by_name: dict[str, str] = {"connection_type": "ESC_CONNECTION_TYPE",
                                          "failure_flags": "ESC_FAILURE_FLAGS"}
    fieldunits_by_name: dict[str, str] = {"time_usec": "us", "temperature": "cdegC"}
    native_format = bytearray(b"<QIHHhBBBB")
    orders = [5, 0, 2, 6, 7, 8, 3, 1, 4]
    lengths = [1, 4, 1, 4, 4, 1, 1, 1, 1]
    array_lengths = [0, 4, 0, 4, 4, 0, 0, 0, 0]  # wire order, as pymavlink's generated classes have it
    crc_extra = 251
    unpacker = struct.Struct("<Q4IH4H4hBBBB")
    instance_field = "index"
    instance_offset = 42

    def __init__(self, index: int, time_usec: int, counter: int, count: int, connection_type: int, info: int,
                 failure_flags: Sequence[int], error_count: Sequence[int], temperature: Sequence[int]) -> None:
        mavlink.MAVLink_message.__init__(self, MSG_ID_ESC_INFO, self.msgname)
        self._fieldnames = self.fieldnames
        self._instance_field = self.instance_field
        self._instance_offset = self.instance_offset
        self.index = index
        self.time_usec = time_usec
        self.counter = counter
        self.count = count
        self.connection_type = connection_type
        self.info = info
        self.failure_flags = failure_flags
        self.error_count = error_count
        self.temperature = temperature

    def pack(self, mav: mavlink.MAVLink, force_mavlink1: bool = False) -> bytes:
        return self._pack(mav, self.crc_extra,
                          self.unpacker.pack(self.time_usec, *self.error_count[:4], self.counter,
                                             *self.failure_flags[:4], *self.temperature[:4], self.index,
                                             self.count, self.connection_type, self.info),
                          force_mavlink1=force_mavlink1)


def register_esc_messages() -> None:
    """Make the common dialect's decoder know ESC_INFO and ESC_STATUS (idempotent)."""
    mavlink.mavlink_map.setdefault(MSG_ID_ESC_INFO, MAVLink_esc_info_message)
    register_esc_status()


register_esc_messages()
