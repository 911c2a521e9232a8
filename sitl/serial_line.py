"""A serial line for hardware-in-the-loop rehearsal: a pty pair per end and an emulated cable.

`SerialLineEmulator` opens two pseudo-terminals. `octo-sitl --listen serial:END_A:BAUD` and
`octo-autopilot --sim serial:END_B:BAUD` open their slave ends as they would open real
UARTs; between the two masters the emulator carries the bytes as the real line would:

- a byte-rate limit of baud / 10 bytes per second (8N1: 10 bits a byte on the wire), so a
  frame takes len / rate seconds to cross and frames queue behind one another;
- latency plus uniform jitter in [0, jitter] per frame, never reordering (a wire is FIFO);
- loss: each MAVLink frame is lost with probability `loss` (a corrupted frame fails its
  CRC at the receiver, so it is as good as lost); bytes between frames pass unchanged;
- optionally a finite transmit buffer (`buffer_bytes`; `octo-sim hil` uses 4096, the Linux
  serial core's UART_XMIT_SIZE): a frame that does not fit behind the bytes still waiting for
  the wire is dropped (counted as overflow), as a writer to a full non-blocking port loses
  it, instead of queueing for ever. None (the default) queues without limit.

Randomness comes from an explicit seed. Statistics are kept per direction: frames, losses,
overflows, the delay of each delivered frame from the moment the emulator took it in (line
time: queueing behind earlier frames, serialisation, latency, jitter) and how late the
emulator itself delivered it (time its thread was not running: a stalled machine), so that a
rehearsal tells the line's delays from the host's.
"""
from __future__ import annotations

import copy
import os
import random
import select
import threading
import time
import tty
from collections import deque
from dataclasses import dataclass, field, replace

from octo_core.loop_stats import LogHistogram

MAVLINK1_MAGIC, MAVLINK2_MAGIC = 0xFE, 0xFD
_SIGNED = 0x01


@dataclass(frozen=True)
class LineModel:
    """What the emulated line does to the bytes it carries."""

    baud: int = 921600
    latency_s: float = 0.002
    jitter_s: float = 0.001
    loss: float = 0.01
    seed: int = 0
    buffer_bytes: int | None = None

    def __post_init__(self) -> None:
        if self.baud <= 0:
            raise ValueError(f"baud must be positive, got {self.baud}")
        if self.latency_s < 0 or self.jitter_s < 0:
            raise ValueError("latency and jitter must not be negative")
        if not 0.0 <= self.loss < 1.0:
            raise ValueError(f"loss must be in [0, 1), got {self.loss}")
        if self.buffer_bytes is not None and self.buffer_bytes <= 0:
            raise ValueError(f"buffer_bytes must be positive, got {self.buffer_bytes}")

    @property
    def bytes_per_s(self) -> float:
        """8N1: a start bit, eight data bits and a stop bit per byte."""
        return self.baud / 10.0


class FrameSplitter:
    """Cuts a byte stream into MAVLink v1/v2 frames (and the runs of other bytes between them)."""

    def __init__(self) -> None:
        self.buf = bytearray()

    def feed(self, data: bytes) -> list[bytes]:
        self.buf += data
        out: list[bytes] = []
        while self.buf:
            magic = self.buf[0]
            if magic not in (MAVLINK1_MAGIC, MAVLINK2_MAGIC):
                i = 1
                while i < len(self.buf) and self.buf[i] not in (MAVLINK1_MAGIC, MAVLINK2_MAGIC):
                    i += 1
                out.append(bytes(self.buf[:i]))
                del self.buf[:i]
                continue
            if len(self.buf) < 3:
                break
            n = self.buf[1]
            if magic == MAVLINK2_MAGIC:
                size = 12 + n + (13 if self.buf[2] & _SIGNED else 0)
            else:
                size = 8 + n
            if len(self.buf) < size:
                break
            out.append(bytes(self.buf[:size]))
            del self.buf[:size]
        return out


@dataclass
class DirectionStats:
    frames: int = 0
    frames_lost: int = 0  # to line noise (`loss`)
    frames_overflow: int = 0  # did not fit the transmit buffer
    bytes_overrun: int = 0  # delivered while the receiving end had no room (nobody reading)
    bytes_in: int = 0
    bytes_out: int = 0
    max_delay_s: float = 0.0
    delay_sum_s: float = 0.0
    max_late_s: float = 0.0
    late_sum_s: float = 0.0
    delays: LogHistogram = field(default_factory=LogHistogram, repr=False)  # per delivered frame, fixed memory

    @property
    def delivered(self) -> int:
        return self.frames - self.frames_lost - self.frames_overflow

    @property
    def mean_delay_s(self) -> float:
        return self.delay_sum_s / self.delivered if self.delivered else 0.0

    @property
    def mean_late_s(self) -> float:
        return self.late_sum_s / self.delivered if self.delivered else 0.0

    def delay_percentile_s(self, q: float) -> float:
        """The q-th percentile of the delivered frames' delays, within LogHistogram's relative error."""
        return self.delays.quantile(q / 100.0)

    def snapshot(self) -> DirectionStats:
        """A copy as of now (the line thread keeps counting in this one)."""
        return replace(self, delays=copy.deepcopy(self.delays))

    def as_dict(self) -> dict:
        """Counts and delays (seconds), for a report."""
        return {"frames": self.frames, "frames_lost": self.frames_lost, "frames_overflow": self.frames_overflow,
                "bytes_in": self.bytes_in, "bytes_out": self.bytes_out, "bytes_overrun": self.bytes_overrun,
                "delay_mean_s": self.mean_delay_s, "delay_p50_s": self.delay_percentile_s(50),
                "delay_p99_s": self.delay_percentile_s(99), "delay_max_s": self.max_delay_s,
                "emulator_late_mean_s": self.mean_late_s, "emulator_late_max_s": self.max_late_s}


@dataclass
class _Direction:
    """One direction of the cable: frames scheduled for delivery in order."""

    model: LineModel
    rng: random.Random
    splitter: FrameSplitter = field(default_factory=FrameSplitter)
    queue: deque = field(default_factory=deque)  # (deliver_at, sent_at, bytes)
    line_free_at: float = 0.0
    last_delivery: float = 0.0
    stats: DirectionStats = field(default_factory=DirectionStats)

    def accept(self, data: bytes, now: float) -> None:
        self.stats.bytes_in += len(data)
        for chunk in self.splitter.feed(data):
            is_frame = chunk[0] in (MAVLINK1_MAGIC, MAVLINK2_MAGIC)
            if is_frame:
                self.stats.frames += 1
            waiting = max(0.0, self.line_free_at - now) * self.model.bytes_per_s  # bytes not yet on the wire
            if is_frame and self.model.buffer_bytes is not None and waiting + len(chunk) > self.model.buffer_bytes:
                self.stats.frames_overflow += 1
                continue
            start = max(now, self.line_free_at)
            self.line_free_at = start + len(chunk) / self.model.bytes_per_s
            if is_frame and self.rng.random() < self.model.loss:
                self.stats.frames_lost += 1
                continue
            arrive = self.line_free_at + self.model.latency_s + self.rng.uniform(0.0, self.model.jitter_s)
            arrive = max(arrive, self.last_delivery)
            self.last_delivery = arrive
            self.queue.append((arrive, now, chunk))

    def due(self, now: float) -> bytes:
        out = bytearray()
        st = self.stats
        while self.queue and self.queue[0][0] <= now:
            arrive, sent, chunk = self.queue.popleft()
            out += chunk
            delay, late = now - sent, now - arrive
            st.max_delay_s = max(st.max_delay_s, delay)
            st.delay_sum_s += delay
            st.max_late_s = max(st.max_late_s, late)
            st.late_sum_s += late
            st.delays.add(delay)
        self.stats.bytes_out += len(out)
        return bytes(out)

    def next_due(self) -> float | None:
        return self.queue[0][0] if self.queue else None


def _open_pty() -> tuple[int, int, str]:
    master, slave = os.openpty()
    tty.setraw(slave)  # no echo, no line discipline: a cable, not a terminal
    os.set_blocking(master, False)
    return master, slave, os.ttyname(slave)


class SerialLineEmulator:
    """Two pty ends joined by an emulated line, served by a background thread."""

    def __init__(self, model: LineModel) -> None:
        self.model = model
        rng = random.Random(model.seed)
        self._masters: list[int] = []
        self._slaves: list[int] = []
        paths = []
        for _ in range(2):
            m, s, p = _open_pty()
            self._masters.append(m)
            self._slaves.append(s)
            paths.append(p)
        self.end_a, self.end_b = paths
        # a_to_b carries what the program on end A writes to the program on end B
        self.a_to_b = _Direction(model, random.Random(rng.random()))
        self.b_to_a = _Direction(model, random.Random(rng.random()))
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="serial-line", daemon=True)

    def start(self) -> SerialLineEmulator:
        self._thread.start()
        return self

    def _read(self, fd: int) -> bytes:
        try:
            return os.read(fd, 65536)
        except (BlockingIOError, InterruptedError):
            return b""
        except OSError:  # EIO while no program holds the slave end open
            return b""

    def _write(self, fd: int, data: bytes, direction: _Direction) -> None:
        """Deliver without waiting: bytes the receiving end has no room for are lost, as a UART's
        receive overrun loses them when nobody reads the port (and this thread never stalls)."""
        view = memoryview(data)
        while view:
            try:
                n = os.write(fd, view)
            except InterruptedError:
                continue
            except OSError:  # BlockingIOError (full) or the end is gone
                break
            view = view[n:]
        direction.stats.bytes_overrun += len(view)

    def _run(self) -> None:
        ma, mb = self._masters
        while not self._stop.is_set():
            now = time.monotonic()
            dues = [d for d in (self.a_to_b.next_due(), self.b_to_a.next_due()) if d is not None]
            timeout = min([0.05] + [max(0.0, d - now) for d in dues])
            readable, _, _ = select.select([ma, mb], [], [], timeout)
            now = time.monotonic()
            if ma in readable:
                self.a_to_b.accept(self._read(ma), now)
            if mb in readable:
                self.b_to_a.accept(self._read(mb), now)
            out_b = self.a_to_b.due(now)
            if out_b:
                self._write(mb, out_b, self.a_to_b)
            out_a = self.b_to_a.due(now)
            if out_a:
                self._write(ma, out_a, self.b_to_a)

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        for fd in self._masters + self._slaves:
            try:
                os.close(fd)
            except OSError:
                pass
        self._masters, self._slaves = [], []

    def __enter__(self) -> SerialLineEmulator:
        return self.start()

    def __exit__(self, *_: object) -> None:
        self.stop()
