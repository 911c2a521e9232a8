"""The HIL serial-line emulator and the link budget."""
from __future__ import annotations

import os
import random
import select
import time
import tracemalloc

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from octo_core.loop_stats import HIST_RELATIVE_ERROR
from sitl.link_budget import FIT_UTILISATION, frame_bytes, max_fitting_rate, simulator_link
from sitl.serial_line import FrameSplitter, LineModel, SerialLineEmulator, _Direction


def frames(n: int) -> list[bytes]:
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    return [mav.hil_actuator_controls_encode(i, [0.5] * 16, 129, 1).pack(mav) for i in range(n)]


def read_for(fd: int, seconds: float, want: int) -> bytes:
    out = b""
    end = time.monotonic() + seconds
    while len(out) < want and time.monotonic() < end:
        r, _, _ = select.select([fd], [], [], 0.05)
        if r:
            out += os.read(fd, 65536)
    return out


def open_end(path: str) -> int:
    import tty
    fd = os.open(path, os.O_RDWR | os.O_NOCTTY)
    tty.setraw(fd)
    return fd


def test_frame_splitter_keeps_frames_whole_across_chunks() -> None:
    data = b"\x00garbage" + b"".join(frames(3))
    sp = FrameSplitter()
    out = []
    for i in range(0, len(data), 7):
        out += sp.feed(data[i:i + 7])
    assert b"".join(out) == data
    assert [len(c) for c in out if c[0] == 0xFD] == [len(frames(1)[0])] * 3


def test_bytes_cross_in_order_with_latency_and_rate_limit() -> None:
    model = LineModel(baud=115200, latency_s=0.02, jitter_s=0.0, loss=0.0)
    payload = b"".join(frames(50))  # 50 x 93 B = 4650 B: 0.40 s at 11520 B/s
    with SerialLineEmulator(model) as line:
        a, b = open_end(line.end_a), open_end(line.end_b)
        try:
            t0 = time.monotonic()
            os.write(a, payload)
            got = read_for(b, 3.0, len(payload))
            elapsed = time.monotonic() - t0
            assert got == payload
            assert len(payload) / model.bytes_per_s + 0.02 <= elapsed + 0.01
            assert elapsed < 1.5
            # and the other way
            os.write(b, frames(1)[0])
            assert read_for(a, 1.0, 93) == frames(1)[0]
        finally:
            os.close(a)
            os.close(b)
    assert line.a_to_b.stats.frames == 50 and line.a_to_b.stats.frames_lost == 0


def test_loss_drops_whole_frames_at_the_given_rate() -> None:
    model = LineModel(baud=921600, latency_s=0.0, jitter_s=0.0, loss=0.2, seed=5)
    with SerialLineEmulator(model) as line:
        a, b = open_end(line.end_a), open_end(line.end_b)
        try:
            sent = frames(500)
            for f in sent:
                os.write(a, f)
            got = read_for(b, 1.0, 10**6)
        finally:
            os.close(a)
            os.close(b)
    parsed = FrameSplitter().feed(got)
    assert all(p in sent for p in parsed)
    lost = line.a_to_b.stats.frames_lost
    assert len(parsed) == 500 - lost
    assert 60 <= lost <= 140  # 20 % of 500, generously


def test_delay_statistics_match_the_delays_in_fixed_memory() -> None:
    """Percentiles of the delivered frames' delays within the histogram's error, and a long
    rehearsal keeps no per-frame list (it kept one float per frame)."""
    direction = _Direction(LineModel(loss=0.0), random.Random(5))
    frame = frames(1)[0]
    rng = random.Random(6)
    sent: list[float] = []
    delays = np.empty(65_000)  # allocated before the count starts
    got = [0]

    def run(n: int, start: int) -> None:
        for k in range(start, start + n):
            direction.accept(frame, k * 2e-3)  # a frame takes 1.4 ms on the line
            sent.append(k * 2e-3)
            now = k * 2e-3 + rng.uniform(0.0, 0.02)
            for _ in range(len(direction.due(now)) // len(frame)):
                delays[got[0]] = now - sent.pop(0)
                got[0] += 1

    run(5_000, 0)
    tracemalloc.start()
    try:
        before = tracemalloc.get_traced_memory()[0]
        run(60_000, 5_000)
        kept = tracemalloc.get_traced_memory()[0] - before
    finally:
        tracemalloc.stop()
    stats = direction.stats
    delays = delays[:got[0]]
    for q in (50, 99):
        exact = np.percentile(delays, q, method="lower")
        assert abs(stats.delay_percentile_s(q) - exact) <= HIST_RELATIVE_ERROR * (1 + 1e-9) * exact
    assert stats.max_delay_s == delays.max()
    assert kept < 64 * 1024, kept


def test_line_model_rejects_nonsense() -> None:
    with pytest.raises(ValueError):
        LineModel(baud=0)
    with pytest.raises(ValueError):
        LineModel(loss=1.0)


def test_budget_refuses_57600_and_says_what_fits() -> None:
    budget = simulator_link(57600, 500, 500)
    assert not budget.fits
    assert "57600 baud" in budget.report()
    fast = simulator_link(921600, 250, 250)
    assert fast.fits
    r = max_fitting_rate(921600)
    assert 250 <= r < 500
    assert simulator_link(921600, r, r).utilisation(simulator_link(921600, r, r).directions[0]) \
        == pytest.approx(FIT_UTILISATION)
    assert frame_bytes("HIL_ACTUATOR_CONTROLS") == 12 + 81
