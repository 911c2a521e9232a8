"""Listen on a UDP port for what an autopilot endpoint sends there, for a bounded time.

One helper for the places that only overhear a stack's telemetry without talking to it (the
demo's readiness handshake, the container healthcheck, the soak's and the pacing benchmark's
clocks): bind, parse with pymavlink (robustly: bad bytes are skipped), give up at a deadline.
"""
from __future__ import annotations

import socket
import time
from collections.abc import Iterator

from pymavlink.dialects.v20 import common as mavlink


def udp_messages(port: int, timeout_s: float, host: str = "127.0.0.1",
                 poll_s: float = 0.2) -> Iterator[mavlink.MAVLink_message | None]:
    """Bind UDP host:port (OSError if it is taken) and yield every MAVLink message received
    until `timeout_s` has passed, and None after each `poll_s` without one, so that a caller
    can look at other things meanwhile."""
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    deadline = time.monotonic() + timeout_s
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind((host, port))
        while (left := deadline - time.monotonic()) > 0:
            sock.settimeout(min(poll_s, left))
            try:
                data = sock.recv(65536)
            except TimeoutError:
                yield None
                continue
            for msg in parser.parse_buffer(data) or []:
                if msg.get_type() != "BAD_DATA":
                    yield msg
