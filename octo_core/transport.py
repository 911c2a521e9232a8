"""MAVLink over a byte link, shared by both processes: framing, counters, dropped-message reports.

Framing is pymavlink's (`pymavlink.dialects.v20.common`, robust parsing, with the
simulator link's faster decoder from octo_core.sim_link_messages); the byte links
themselves are in octo_core.byte_links. `pin_to_cpu` places a process of the lockstep pair.
"""
from __future__ import annotations

import os
import select
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink

from octo_core.byte_links import ByteLink
from octo_core.sim_link_messages import encode, new_codec


def pin_to_cpu(cpu: int) -> None:
    """Run this process on one CPU only (Linux).

    In lockstep the two processes strictly alternate. Sharing one CPU keeps each wake-up on
    that CPU (on a virtual machine a wake-up sent to another CPU is an inter-processor
    interrupt, twice per exchange). A CPU each with polling (`--spin-us`) avoids the
    wake-ups instead and lets each process's bookkeeping overlap the other's compute
    (gcs_tools.orchestrator.stack.lockstep_placement; docs/SITL.md).
    """
    if not hasattr(os, "sched_setaffinity"):
        raise OSError("CPU pinning needs Linux (os.sched_setaffinity)")
    os.sched_setaffinity(0, {cpu})


MAX_DROP_REPORTS = 10  # messages dropped by a handler error, reported one by one; later ones only counted


def report_dropped(report: Callable[[str], None] | None, count: int, msg: mavlink.MAVLink_message,
                   exc: Exception, sender: str = "") -> None:
    """Say that the `count`-th message whose handling raised was dropped (the first
    MAX_DROP_REPORTS of them). The processes validate what peers send (tests/test_fuzz.py), so
    a count above zero is a bug: the line asks for a report."""
    if report is not None and count <= MAX_DROP_REPORTS:
        report(f"dropped a {msg.get_type()}{sender} that raised {exc!r} (report this)")


@dataclass
class LinkCounters:
    """What crossed a link, and what was thrown away (nothing a peer sends raises)."""

    bytes_in: int = 0
    bytes_out: int = 0
    messages_in: int = 0
    messages_out: int = 0
    garbage_bytes: int = 0  # bytes before any frame start
    bad_crc: int = 0  # frames whose checksum failed
    bad_frames: int = 0  # other undecodable frames (length, flags, payload)
    unknown: int = 0  # well-formed frames of message ids we do not know
    send_dropped: int = 0  # batches not sent (no peer, or its buffer full)
    by_type: dict[str, int] = field(default_factory=dict)

    def as_dict(self) -> dict[str, int]:
        return {k: v for k, v in self.__dict__.items() if k != "by_type"}


class MavlinkPort:
    """MAVLink over a byte link: receive decoded messages, send batches in one write."""

    def __init__(self, link: ByteLink, src_system: int, src_component: int) -> None:
        self.link = link
        self.src = (src_system, src_component)
        self.mav = new_codec(src_system, src_component)
        self.counters = LinkCounters()
        self._generation = link.generation

    def _check_generation(self) -> None:
        if self.link.generation != self._generation:
            # A new peer stream: drop any half frame left by the previous peer.
            self._generation = self.link.generation
            seq = self.mav.seq
            self.mav = new_codec(*self.src)
            self.mav.seq = seq

    def feed(self, data: bytes) -> list[mavlink.MAVLink_message]:
        """Parse bytes into good messages, counting the bad ones."""
        if not data:
            return []
        self.counters.bytes_in += len(data)
        out: list[mavlink.MAVLink_message] = []
        for msg in self.mav.parse_buffer(data) or ():
            msg_id = msg.get_msgId()
            if msg_id == mavlink.MAVLINK_MSG_ID_BAD_DATA:
                reason = getattr(msg, "reason", "")
                if reason == "Bad prefix":
                    self.counters.garbage_bytes += len(msg.get_msgbuf())
                elif "CRC" in reason:
                    self.counters.bad_crc += 1
                else:
                    self.counters.bad_frames += 1
                continue
            if isinstance(msg, mavlink.MAVLink_unknown):
                self.counters.unknown += 1
                continue
            self.counters.messages_in += 1
            name = msg.get_type()
            self.counters.by_type[name] = self.counters.by_type.get(name, 0) + 1
            out.append(msg)
        return out

    def receive(self, timeout_s: float, spin_s: float = 0.0) -> list[mavlink.MAVLink_message]:
        """Every good message that arrives within `timeout_s` (all that are there once any are).

        With `spin_s` > 0 it polls without sleeping for that long before blocking in select():
        in lockstep the peer's answer usually comes sooner than a sleeping process is woken,
        twice per exchange (docs/SITL.md, "Speed of the lockstep link").
        """
        data = b""
        if spin_s > 0:
            end = time.perf_counter() + min(spin_s, timeout_s)
            while not data and time.perf_counter() < end:
                data = self.link.read()
        if not data and timeout_s > 0:
            fds = self.link.filenos()
            if fds:
                select.select(fds, [], [], timeout_s)
            else:
                time.sleep(timeout_s)
            data = self.link.read()
        elif not data:
            data = self.link.read()
        self._check_generation()
        return self.feed(data)

    def pack(self, msg: mavlink.MAVLink_message) -> bytes:
        """Encode one message with this port's identity and sequence."""
        return encode(self.mav, msg)

    def send(self, *msgs: mavlink.MAVLink_message) -> bool:
        """Send messages in one write; False (and counted) if the link took none of it."""
        return self.send_bytes(b"".join(self.pack(m) for m in msgs), len(msgs))

    def send_bytes(self, data: bytes, n_messages: int) -> bool:
        """Send pre-encoded messages in one write."""
        if self.link.write(data):
            self.counters.bytes_out += len(data)
            self.counters.messages_out += n_messages
            return True
        self.counters.send_dropped += 1
        return False

    def close(self) -> None:
        self.link.close()
