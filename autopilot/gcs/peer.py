"""Who a GCS-link message came from, and the send callback every protocol is given."""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink


@dataclass(frozen=True)
class Peer:
    """Who a message came from: the endpoint it arrived on and its MAVLink address."""

    link: str
    sysid: int
    compid: int


Send = Callable[[Peer, mavlink.MAVLink_message], None]
