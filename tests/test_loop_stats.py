"""octo_core.loop_stats: streaming quantiles within their documented error, memory that stays flat."""
from __future__ import annotations

import socket
import tracemalloc

import numpy as np
import pytest

from autopilot.control.absmc import AbsmcController
from autopilot.flight_loop import FlightLoop
from autopilot.gcs.link import EndpointConfig, GcsLink
from autopilot.gcs.telemetry import loop_timing
from autopilot.vehicle.commander import Commander
from octo_core.airframe import load_airframe
from octo_core.geodesy import DEFAULT_HOME, LocalTangentPlane
from octo_core.loop_stats import HIST_RELATIVE_ERROR, LogHistogram, LoopStats
from octo_core.state import VehicleState
from processes import free_port

QUANTILES = (0.0, 0.01, 0.5, 0.9, 0.99, 0.999, 1.0)
TOLERANCE = HIST_RELATIVE_ERROR * (1 + 1e-9)  # floating point at a bin's edge


def seeded_samples() -> dict[str, np.ndarray]:
    rng = np.random.default_rng(20261218)
    return {"lognormal compute times": rng.lognormal(np.log(1e-4), 1.0, 50_000),
            "period errors, a few spikes": np.abs(rng.normal(0.0, 2e-6, 50_000)) + (rng.random(50_000) < 0.01) * 3e-3,
            "uniform": rng.uniform(1e-6, 1.0, 50_000)}


@pytest.mark.parametrize("name", list(seeded_samples()))
def test_quantiles_are_within_the_documented_relative_error_of_numpy(name: str) -> None:
    x = seeded_samples()[name]
    h = LogHistogram()
    for v in x.tolist():
        h.add(v)
    for q in QUANTILES:
        exact = np.percentile(x, 100 * q, method="lower")  # the sample of rank floor(q (n - 1))
        assert abs(h.quantile(q) - exact) <= TOLERANCE * exact, (name, q)
    assert h.count == len(x) and h.min == x.min() and h.max == x.max()
    assert h.mean == pytest.approx(x.mean(), rel=1e-12)


def test_values_outside_the_resolved_range_report_the_extremes_seen() -> None:
    h = LogHistogram(lo=1e-6, hi=1.0)
    for v in (0.0, 5e-7, 2.0, 7.0, float("nan")):  # NaN is counted, never raises in the loop
        h.add(v)
    assert h.quantile(0.0) == 0.0 and h.quantile(0.25) == 0.0
    assert h.quantile(0.75) == 7.0 and h.quantile(1.0) == 7.0
    assert LogHistogram().quantile(0.99) == 0.0


def test_whole_run_summary_matches_the_exact_figures() -> None:
    rng = np.random.default_rng(7)
    nominal = 0.002
    t = np.cumsum(nominal + rng.normal(0.0, 5e-5, 20_000))
    compute = rng.lognormal(np.log(2e-4), 0.5, 20_000)
    stats = LoopStats(nominal)
    for tk, ck in zip(t.tolist(), compute.tolist()):
        stats.tick(tk, ck)
    s = stats.summary()
    err = np.abs(np.diff(t) - nominal)
    assert s.ticks == 20_000
    assert s.period_mean_ms == pytest.approx(np.diff(t).mean() * 1e3, rel=1e-9)
    assert s.period_error_max_ms == pytest.approx(err.max() * 1e3, rel=1e-12)
    assert s.compute_mean_ms == pytest.approx(compute.mean() * 1e3, rel=1e-9)
    assert s.compute_max_ms == pytest.approx(compute.max() * 1e3, rel=1e-12)
    assert s.period_error_p99_ms == pytest.approx(np.percentile(err, 99, method="lower") * 1e3, rel=TOLERANCE)
    assert s.compute_p99_ms == pytest.approx(np.percentile(compute, 99, method="lower") * 1e3, rel=TOLERANCE)
    assert s.overruns == int(np.sum(compute > nominal))


def traced_growth(run, warm_up, n: int) -> int:
    """Bytes still allocated after `run(n)`, counted from after `warm_up()` (tracemalloc)."""
    warm_up()
    tracemalloc.start()
    try:
        before = tracemalloc.get_traced_memory()[0]
        run(n)
        return tracemalloc.get_traced_memory()[0] - before
    finally:
        tracemalloc.stop()


def test_loop_stats_memory_stays_flat() -> None:
    """300,000 ticks (10 minutes at 500 Hz) allocate nothing that stays: the per-tick arrays this
    replaced grew by 8.4 MB (16 bytes a tick, doubling)."""
    stats = LoopStats(0.002)
    k = [0]

    def run(n: int) -> None:
        for _ in range(n):
            stats.tick(k[0] * 0.002 + (k[0] % 7) * 1e-6, 1e-4 * (1 + k[0] % 13))
            k[0] += 1

    growth = traced_growth(run, lambda: run(20_000), 300_000)
    assert stats.summary().ticks == 320_000
    assert growth < 64 * 1024, growth


def test_flight_loop_with_its_gcs_link_stays_flat_in_a_long_session() -> None:
    """The autopilot's per-tick path (FlightLoop, Commander, GcsLink with telemetry and the loop
    timing streams) idling for 80 simulated seconds allocates nothing that it keeps (with the
    per-tick arrays this replaced: 1.1 MB)."""
    airframe = load_airframe()
    controller = AbsmcController(airframe)
    now = [0.0]
    commander = Commander(controller, LocalTangentPlane(DEFAULT_HOME), clock=lambda: now[0])
    loop = FlightLoop(airframe, controller, 500.0, commander=commander)
    nobody = free_port(socket.SOCK_DGRAM)
    link = GcsLink(commander, [EndpointConfig("127.0.0.1", 0, "127.0.0.1", nobody, 50.0)],
                   clock=lambda: now[0], loop_stats=lambda: loop_timing(loop.stats))
    state = VehicleState()
    k = [0]

    def run(n: int) -> None:
        for _ in range(n):
            now[0] = k[0] * 0.002
            loop.control(now[0], state)
            link.poll()
            k[0] += 1

    try:
        growth = traced_growth(run, lambda: run(10_000), 40_000)
    finally:
        for ep in link.endpoints.values():
            ep.close()
    assert loop.stats.summary().ticks == 50_000
    assert growth < 128 * 1024, growth
