"""What the mission wire format means, shared by the autopilot and the ground tools.

MISSION_ITEM_INT carries latitude/longitude as degE7 and local x/y as metres x 1e4, by
frame (`xy_scale`); INT32_MAX in x/y means "unset". The project's own mission commands sit
in the MAV_CMD_USER range (docs/GCS_LINK.md).
"""
from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink

MAV_CMD_OCTO_STEP = mavlink.MAV_CMD_WAYPOINT_USER_1    # 31000: paper Case 1, instant step
MAV_CMD_OCTO_CIRCLE = mavlink.MAV_CMD_WAYPOINT_USER_2  # 31001: paper Case 2, circle from the item's start

INT32_MAX = 2**31 - 1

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
