"""The model-based propeller fault detector (autopilot.vehicle.propeller_monitor): synthetic
observer estimates, and one in-process flight with a broken propeller."""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pytest

from autopilot.control.absmc import M_DHAT_RAW, AbsmcController
from autopilot.control.references import paper_case, sample_trajectory
from autopilot.vehicle.propeller_monitor import (
    DELTA_ON,
    EFFICIENCY,
    HEALTHY,
    HOLD_S,
    N_PARAMS,
    P_WEIGHTS,
    RECOVER_S,
    PropellerMonitor,
    deficit_fit,
    state_slices,
)
from octo_core.airframe import load_airframe
from octo_core.rates import CONTROL_RATE_HZ, PHYSICS_RATE_HZ, steps_per_period
from sitl.plant import Plant
from sitl.scenario_file import load_scenario

AIRFRAME = load_airframe()
N = AIRFRAME.n_rotors
B = np.ascontiguousarray(AIRFRAME.effectiveness())
HOVER_N = AIRFRAME.mass_kg * AIRFRAME.gravity / N
LEVEL = np.array([1.0, 0.0, 0.0, 0.0])
DT = 1.0 / CONTROL_RATE_HZ
LATENCY_LIMIT_S = 0.300  # issue 11: a broken propeller isolated within 300 ms


def estimate_of(residual: np.ndarray, quat: np.ndarray = LEVEL) -> np.ndarray:
    """The observer's d̂ [F NED, τ FRD] that a body-frame deficit r = [T, τx, τy, τz] leaves:
    the thrust deficit along the body z axis (down), the torques with the opposite sign."""
    qw, qx, qy, qz = quat
    body_z = np.array([2 * (qx * qz + qw * qy), 2 * (qy * qz - qw * qx), 1 - 2 * (qx * qx + qy * qy)])
    return np.concatenate((residual[0] * body_z, -residual[1:]))


def run_synthetic(monitor: PropellerMonitor, residual_at, seconds: float, x5: np.ndarray | None = None,
                  excluded: tuple[int, ...] = (), airborne: bool = True, quat: np.ndarray = LEVEL,
                  t0: float = 0.0, matrix: np.ndarray = B) -> list[tuple[float, int, str]]:
    """Feed the monitor d̂ from residual_at(t) (a body-frame deficit) every control period."""
    thrusts = np.full(N, HOVER_N) if x5 is None else x5
    events = []
    for k in range(int(round(seconds / DT))):
        t = t0 + k * DT
        for rotor, kind in monitor.update(t, estimate_of(residual_at(t), quat), quat, thrusts, matrix,
                                          excluded, airborne):
            events.append((t, rotor, kind))
    return events


def lagged_fault(rotor: int, efficiency: float, onset: float = 0.1, thrust: float = HOVER_N,
                 bandwidth: float = 8.0):
    """The deficit of rotor `rotor` at `efficiency` from `onset`, through the observer's first-order lag."""
    column = B[:, rotor - 1]

    def residual(t: float) -> np.ndarray:
        if t < onset:
            return np.zeros(4)
        return (1.0 - efficiency) * thrust * (1.0 - math.exp(-bandwidth * (t - onset))) * column
    return residual


@pytest.mark.parametrize("efficiency", [0.0, 0.5])
@pytest.mark.parametrize("rotor", range(1, N + 1))
def test_each_rotor_and_fault_size_isolated(rotor: int, efficiency: float) -> None:
    monitor = PropellerMonitor(AIRFRAME)
    events = run_synthetic(monitor, lagged_fault(rotor, efficiency), 1.5)
    assert [(r, k) for _, r, k in events] == [(rotor, EFFICIENCY)]
    assert events[0][0] - 0.1 < LATENCY_LIMIT_S
    assert monitor.efficiency_estimate[rotor - 1] == pytest.approx(efficiency, abs=0.02)
    others = np.delete(monitor.efficiency_estimate, rotor - 1)
    assert np.all(others == 1.0)


@pytest.mark.parametrize("upper", [1, 3, 5, 7])
def test_upper_and_lower_rotor_of_an_arm_told_apart_by_the_yaw_sign(upper: int) -> None:
    lower = upper + 1
    assert B[0, upper - 1] == B[0, lower - 1] and B[1, upper - 1] == B[1, lower - 1]
    assert B[2, upper - 1] == B[2, lower - 1] and B[3, upper - 1] == -B[3, lower - 1]
    for faulty, other in ((upper, lower), (lower, upper)):
        monitor = PropellerMonitor(AIRFRAME)
        events = run_synthetic(monitor, lagged_fault(faulty, 0.0), 1.0)
        assert [(r, k) for _, r, k in events] == [(faulty, EFFICIENCY)]
        assert monitor.explained[other - 1] < 0.5 * monitor.explained[faulty - 1]


def test_excluded_rotors_are_not_flagged_and_keep_their_estimate() -> None:
    monitor = PropellerMonitor(AIRFRAME)
    assert run_synthetic(monitor, lagged_fault(3, 0.0), 1.0, excluded=(3,)) == []
    assert monitor.efficiency_estimate[3 - 1] == 1.0
    # Its deficit is not blamed on its arm's other rotor either: the yaw sign is wrong.
    assert monitor.kinds == [HEALTHY] * N
    # A flagged rotor, excluded once reconfigured, keeps its η̂ whatever the residual.
    monitor = PropellerMonitor(AIRFRAME)
    run_synthetic(monitor, lagged_fault(5, 0.0), 1.0)
    eta = monitor.efficiency_estimate[5 - 1]
    assert monitor.kinds[5 - 1] == EFFICIENCY and eta < 0.05
    assert run_synthetic(monitor, lambda t: np.zeros(4), 2.0, excluded=(5,), t0=1.0) == []
    assert monitor.efficiency_estimate[5 - 1] == eta and monitor.kinds[5 - 1] == EFFICIENCY


def test_the_estimate_is_kept_when_the_reconfigured_model_removes_the_deficit() -> None:
    monitor = PropellerMonitor(AIRFRAME)
    run_synthetic(monitor, lagged_fault(2, 0.5), 1.0)
    assert monitor.kinds[2 - 1] == EFFICIENCY
    eta = monitor.efficiency_estimate[2 - 1]
    reconfigured = B.copy()
    reconfigured[:, 2 - 1] *= eta  # the allocation's model now matches the rotor: d̂ goes back to 0
    events = run_synthetic(monitor, lambda t: np.zeros(4), 2 * RECOVER_S, t0=1.0, matrix=reconfigured)
    assert events == []
    assert monitor.kinds[2 - 1] == EFFICIENCY
    assert monitor.efficiency_estimate[2 - 1] == pytest.approx(eta, abs=1e-9)


def test_recovery_when_the_rotor_pushes_again_without_reconfiguration() -> None:
    monitor = PropellerMonitor(AIRFRAME)
    run_synthetic(monitor, lagged_fault(6, 0.0), 1.0)
    assert monitor.kinds[6 - 1] == EFFICIENCY
    fading = lagged_fault(6, 0.0)

    def healing(t: float) -> np.ndarray:
        return fading(t) * math.exp(-8.0 * (t - 1.0))  # the deficit decays through the observer's lag
    events = run_synthetic(monitor, healing, 2 * RECOVER_S, t0=1.0)
    assert [(r, k) for _, r, k in events] == [(6, HEALTHY)]
    assert monitor.efficiency_estimate[6 - 1] == 1.0


def test_no_detection_on_the_ground() -> None:
    monitor = PropellerMonitor(AIRFRAME)
    assert run_synthetic(monitor, lagged_fault(3, 0.0), 1.0, airborne=False) == []
    assert monitor.kinds == [HEALTHY] * N and monitor.statistic == 0.0


def test_no_detection_when_the_rotor_thrust_is_too_small_to_tell() -> None:
    monitor = PropellerMonitor(AIRFRAME)
    x5 = np.full(N, HOVER_N)
    x5[3 - 1] = 0.1 * HOVER_N
    assert run_synthetic(monitor, lagged_fault(3, 0.0, thrust=0.1 * HOVER_N), 1.0, x5=x5) == []


@pytest.mark.parametrize("name, residual", [
    ("thrust only (payload, lift)", np.array([3.0 * HOVER_N, 0.0, 0.0, 0.0])),
    ("roll torque only (wind, offset)", np.array([0.0, 0.4 * B[1, 4] * HOVER_N, 0.0, 0.0])),
    ("yaw torque only", np.array([0.0, 0.0, 0.0, 0.8 * B[3, 0] * HOVER_N])),
    ("roll and pitch", np.array([0.0, 0.5 * B[1, 4] * HOVER_N, 0.5 * B[2, 2] * HOVER_N, 0.0])),
])
def test_wind_like_residuals_without_a_rotor_signature_are_rejected(name: str, residual: np.ndarray) -> None:
    monitor = PropellerMonitor(AIRFRAME)
    tilted = np.array([math.cos(0.1), math.sin(0.1), 0.0, 0.0])
    assert run_synthetic(monitor, lambda t: residual, 1.0, quat=tilted) == [], name
    assert monitor.statistic == 0.0


def test_the_thrust_deficit_is_read_along_the_tilted_body_axis() -> None:
    """deficit_fit rotates the NED force into the body frame: a tilted vehicle's thrust deficit."""
    quat = np.array([math.cos(0.2), 0.0, math.sin(0.2), 0.0])
    r = np.array([2.0, 0.1, -0.2, 0.03])
    params = np.zeros(N_PARAMS)
    params[P_WEIGHTS:P_WEIGHTS + 4] = 1.0
    state = np.zeros(state_slices(N)["weakest"].stop)
    deficit_fit(estimate_of(r, quat), quat, np.full(N, HOVER_N), B, np.ones(N, dtype=np.bool_), params, state)
    np.testing.assert_allclose(state[state_slices(N)["residual"]], r, atol=1e-12)


def test_a_candidate_must_hold() -> None:
    monitor = PropellerMonitor(AIRFRAME)
    column = B[:, 7 - 1]

    def blip(t: float) -> np.ndarray:  # a full deficit, shorter than the hold time
        return HOVER_N * column if 0.1 <= t < 0.1 + 0.5 * HOLD_S else np.zeros(4)
    assert run_synthetic(monitor, blip, 0.5) == []
    assert DELTA_ON < 1.0


@dataclass
class Flight:
    """One in-process flight with the monitor fed each period: detections and per-tick statistics."""

    onset_s: float | None = None  # the first tick at which the plant's world shows the rotor fault
    events: list[tuple[float, int, str]] = field(default_factory=list)
    statistic: np.ndarray = field(default_factory=lambda: np.zeros(0))
    best: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    efficiency_estimate: np.ndarray = field(default_factory=lambda: np.ones(N))


def fly(case: str, profile: str, seconds: float, scenario: str | None = None,
        fault: tuple[float, int, float] | None = None, mass_scale: float = 1.0, seed: int = 0,
        reconfigure_at: float | None = None) -> Flight:
    """The in-process loop (gcs_tools.orchestrator.inprocess.run_in_process) with the monitor
    after each controller period: fault = (t, rotor, efficiency) injected into the plant; at
    `reconfigure_at` the controller reallocates with the monitor's η̂ (docs/DESIGN.md §11.4)."""
    plant = Plant(AIRFRAME, profile=profile, seed=seed, mass_scale=mass_scale,
                  scenario=load_scenario(scenario, n_rotors=N) if scenario is not None else None)
    ctl = AbsmcController(AIRFRAME)
    monitor = PropellerMonitor(AIRFRAME, ctl.gains.observer_bw_torque)
    n_sub = steps_per_period(PHYSICS_RATE_HZ, CONTROL_RATE_HZ, "plant rate", "control rate")
    n_ticks = int(round(seconds * CONTROL_RATE_HZ)) + 1
    refs = sample_trajectory(paper_case(case), np.arange(n_ticks) * DT)
    flight = Flight(statistic=np.zeros(n_ticks), best=np.zeros(n_ticks, dtype=int))
    motor = ctl.layout["motor"]
    airborne_m = ctl.gains.airborne_altitude_m
    for k in range(n_ticks):
        t = k * DT
        if fault is not None and abs(t - fault[0]) < 0.5 * DT:
            plant.inject_rotor_fault(fault[1], "efficiency", fault[2])
        if flight.onset_s is None and plant.rotor_fault_codes.any():
            flight.onset_s = t
        if reconfigure_at is not None and abs(t - reconfigure_at) < 0.5 * DT:
            ctl.set_rotor_efficiency(monitor.efficiency_estimate)
        meas = plant.measured_array()
        ctl.update_array(meas, refs[k], DT)
        for rotor, kind in monitor.update(t, ctl.mem[M_DHAT_RAW:M_DHAT_RAW + 6], meas[6:10], ctl.x5, ctl.B,
                                          (), -meas[2] > airborne_m):
            flight.events.append((t, rotor, kind))
        flight.statistic[k] = monitor.statistic
        flight.best[k] = monitor.best
        plant.step(ctl.out[motor], n_sub)
    flight.efficiency_estimate = monitor.efficiency_estimate.copy()
    return flight


def test_in_process_broken_propeller_isolated_within_300_ms() -> None:
    flight = fly("circle", "realistic", 15.4, fault=(15.0, 3, 0.0))
    assert flight.onset_s == pytest.approx(15.0)
    assert [(r, k) for _, r, k in flight.events] == [(3, EFFICIENCY)]
    assert flight.events[0][0] - flight.onset_s <= LATENCY_LIMIT_S
    assert flight.efficiency_estimate[3 - 1] < 0.2
