"""MAVLink facts every side of the stack uses, defined once.

- HEARTBEAT_PERIOD_S: the spec's heartbeat rate (1 Hz); peers time a link out after
  several missed heartbeats.
- ARM_FORCE_MAGIC: MAV_CMD_COMPONENT_ARM_DISARM param2 that forces arming or disarming past
  the checks (the spec's 21196, as PX4 and ArduPilot accept it).
"""
from __future__ import annotations

HEARTBEAT_PERIOD_S = 1.0
ARM_FORCE_MAGIC = 21196
