"""Reallocation over the rotors that remain (autopilot.control.reconfiguration, docs/DESIGN.md §11.4).

The allocation's arrays for a failure set must give every wrench the failure-set analysis
(autopilot.control.failure_sets) says the set can reach; a removed rotor is never commanded;
and a flight through a rotor loss reallocates as soon as the ESC telemetry isolates it.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from autopilot.control.absmc import AbsmcController
from autopilot.control.allocation import allocate
from autopilot.control.failure_sets import FULL, failure_table, hover_wrench
from autopilot.control.reconfiguration import allocation_arrays, rotor_efficiency
from autopilot.vehicle.rotor_faults import RotorFaultDetection
from gcs_tools.orchestrator.inprocess import RunConfig, run_in_process
from gcs_tools.runs.metrics import compute_metrics
from octo_core.airframe import load_airframe

AIRFRAME = load_airframe()
N = AIRFRAME.n_rotors
FULL_SETS = [r for r in failure_table(AIRFRAME, 2) if r.failure_class == FULL and r.failed]


def test_kinds_map_to_efficiencies() -> None:
    eta = rotor_efficiency(N, {1: "off", 2: "stuck", 3: "slow", 4: "mismatch", 5: "efficiency"}, {5: 0.6})
    np.testing.assert_array_equal(eta, [0.0, 0.0, 1.0, 0.0, 0.6, 1.0, 1.0, 1.0])
    with pytest.raises(ValueError, match="rotor 9"):
        rotor_efficiency(N, {9: "off"})


def test_healthy_arrays_are_the_nominal_ones() -> None:
    ctl = AbsmcController(AIRFRAME)
    arrays = allocation_arrays(ctl.B_nominal, np.ones(N), AIRFRAME.thrust_min_N, AIRFRAME.thrust_max_N)
    for name in ("B", "Bpinv", "B3pinv", "lo", "hi"):
        np.testing.assert_array_equal(getattr(arrays, name), getattr(ctl, name))


def test_a_removed_rotor_is_pinned_at_zero_and_never_commanded() -> None:
    eta = rotor_efficiency(N, {3: "off", 6: "stuck"})
    a = allocation_arrays(AIRFRAME.effectiveness(), eta, AIRFRAME.thrust_min_N, AIRFRAME.thrust_max_N)
    for i in (2, 5):
        assert a.lo[i] == a.hi[i] == 0.0
        assert not a.B[:, i].any() and not a.Bpinv[i].any() and not a.B3pinv[i].any()
    x = np.zeros(N)
    allocate(hover_wrench(AIRFRAME), a.B, a.Bpinv, a.B3pinv, a.lo, a.hi, x)
    assert x[2] == x[5] == 0.0


@pytest.mark.parametrize("report", FULL_SETS, ids=lambda r: "-".join(map(str, r.failed)))
def test_every_full_control_set_keeps_the_wrench_it_can_reach(report) -> None:
    """Half of each axis margin (both signs, the other axes at hover) is given exactly, inside the box."""
    eta = rotor_efficiency(N, {r: "off" for r in report.failed})
    a = allocation_arrays(AIRFRAME.effectiveness(), eta, AIRFRAME.thrust_min_N, AIRFRAME.thrust_max_N)
    hover = hover_wrench(AIRFRAME)
    for axis, (neg, pos) in enumerate(report.margins.pairs()):
        for sign, margin in ((-1.0, neg), (1.0, pos)):
            w = hover.copy()
            w[axis] += sign * 0.5 * margin
            x = np.zeros(N)
            allocate(w, a.B, a.Bpinv, a.B3pinv, a.lo, a.hi, x)
            delivered = AIRFRAME.effectiveness() @ (eta * x)
            np.testing.assert_allclose(delivered, w, atol=1e-6 * (1 + abs(w).max()),
                                       err_msg=f"set {report.failed}, axis {axis}, sign {sign}")
            assert np.all(x >= a.lo - 1e-9) and np.all(x <= a.hi + 1e-9)


def test_an_efficiency_estimate_scales_the_column() -> None:
    eta = rotor_efficiency(N, {2: "efficiency"}, {2: 0.5})
    a = allocation_arrays(AIRFRAME.effectiveness(), eta, AIRFRAME.thrust_min_N, AIRFRAME.thrust_max_N)
    np.testing.assert_allclose(a.B[:, 1], 0.5 * AIRFRAME.effectiveness()[:, 1])
    assert a.hi[1] == AIRFRAME.thrust_max_N  # the box stays in commanded thrust


def test_detection_reallocates_and_a_new_flight_gives_the_rotors_back() -> None:
    ctl = AbsmcController(AIRFRAME)
    faults = RotorFaultDetection(ctl)
    u = np.full(N, 0.5)
    speeds = AIRFRAME.speed_from_motor_command(u)
    t = 0.0
    for k in range(60):  # rotor 4 reports no speed: off, taken out
        t = 0.002 * k
        reported = speeds.copy()
        reported[3] = 0.0 if t > 0.02 else reported[3]
        faults.after_tick(t, u, reported if k % 10 == 0 else None)
    assert faults.failed == {4: "off"}
    assert ctl.rotor_efficiency[3] == 0.0 and ctl.hi[3] == 0.0
    assert faults.reset() == [(4, "")]
    assert ctl.rotor_efficiency.tolist() == [1.0] * N


def test_a_rotor_lost_in_flight_is_isolated_and_the_circle_goes_on() -> None:
    """Rotor 3 off at 15 s of the circle (shipped scenario rotor-3-off), ideal profile."""
    result = run_in_process(RunConfig(case="circle", scenario="rotor-3-off"))
    m = compute_metrics(result.columns, case="circle", profile="ideal", wall_seconds=result.wall_seconds,
                        thrust_min_N=AIRFRAME.thrust_min_N, thrust_max_N=AIRFRAME.thrust_max_N)
    [fault] = m["rotor_faults"]
    assert fault["rotor"] == 3 and fault["onset_s"] == pytest.approx(15.0)
    assert 0.0 < fault["isolation_latency_s"] <= 0.1
    assert not m["crashed"]
    assert m["max_excursion_after_fault_m"] < 0.05  # the bound: 0.30 m
    assert m["rms_after_fault_m"] < 0.005  # the bound: 0.02 m
    assert np.all(result.columns["T3"][result.columns["t"] > 15.1] == 0.0)


def test_a_broken_propeller_is_found_by_the_observer_and_reallocated(tmp_path: Path) -> None:
    """Rotor 3 at efficiency 0 from 15 s (its speed healthy: only the propeller monitor sees it)."""
    scenario = tmp_path / "broken-propeller-0.toml"
    scenario.write_text('[scenario]\nname = "broken-propeller-0"\n\n[[rotor_fault]]\nrotor = 3\n'
                        'type = "efficiency"\nstart_s = 15.0\nefficiency = 0.0\n')
    result = run_in_process(RunConfig(case="circle", scenario=str(scenario), duration=25.0))
    m = compute_metrics(result.columns, case="circle", profile="ideal", wall_seconds=result.wall_seconds,
                        thrust_min_N=AIRFRAME.thrust_min_N, thrust_max_N=AIRFRAME.thrust_max_N)
    [fault] = m["rotor_faults"]
    assert fault["rotor"] == 3 and 0.0 < fault["isolation_latency_s"] <= 0.3
    assert result.columns["eta3"][-1] < 0.2  # taken out: the estimate found (almost) no thrust
    assert np.all(result.columns["eta1"] == 1.0)
    assert not m["crashed"] and m["max_excursion_after_fault_m"] < 0.3 and m["rms_after_fault_m"] < 0.02


def test_ten_minutes_of_moderate_turbulence_with_realistic_noise_raise_no_alarm() -> None:
    """Issue 11: no false alarm from either detector in 10 minutes of the shipped moderate turbulence,
    realistic profile (noise, motor lag, the lower rotors' loss), through the runners' detection."""
    result = run_in_process(RunConfig(case="circle", profile="realistic", scenario="moderate-turbulence",
                                      duration=600.0))
    assert result.columns["t"][-1] == pytest.approx(600.0)
    for i in range(1, N + 1):
        assert np.all(result.columns[f"eta{i}"] == 1.0), f"rotor {i} flagged"
