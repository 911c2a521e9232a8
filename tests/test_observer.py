"""The disturbance observer (autopilot.control.observer, docs/DESIGN.md §11.3): its kernel on
synthetic states, and flights in-process with an unknown payload and a constant push."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from autopilot.control.absmc import AbsmcController
from autopilot.control.gains import DEFAULT
from autopilot.control.observer import N_OBS_MEM, OBS_FEEDFORWARD, observer_reset, observer_step
from gcs_tools.orchestrator.inprocess import RunConfig, run_in_process
from gcs_tools.runs.metrics import compute_metrics
from octo_core.airframe import load_airframe
from sitl.dynamics import STATE_VEL
from sitl.plant import Plant

DT = 0.002
INERTIA = np.array([3.2, 3.2, 3.2, 0.025, 0.025, 0.043])
L_F, L_T = DEFAULT.observer_bw_force, DEFAULT.observer_bw_torque


def observe(disturbance, seconds: float, airborne: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Integrate M ẋ = f + d with a known, varying f and the disturbance d(t); returns the true d,
    the estimate d̂ and the feed-forward d̂_f at the end."""
    mem = np.zeros(N_OBS_MEM)
    x = np.zeros(6)
    observer_reset(mem, 0, INERTIA, x, L_F, L_T, DT)
    n = int(round(seconds / DT))
    for k in range(n):
        d = disturbance(k * DT)
        f = -d + np.sin(3.0 * k * DT + np.arange(6)) * INERTIA  # what a controller would command
        x = x + DT * (f + d) / INERTIA  # held over the period
        observer_step(mem, 0, INERTIA, x, f, L_F, L_T, DT, airborne)
    return disturbance(n * DT), mem[6:12].copy(), mem[OBS_FEEDFORWARD:OBS_FEEDFORWARD + 6].copy()


CONSTANT = np.array([3.0, -2.0, 5.0, 0.01, -0.02, 0.005])


def test_converges_to_a_constant_disturbance() -> None:
    d, d_hat, d_ff = observe(lambda t: CONSTANT, 3.0)
    scale = np.abs(CONSTANT)
    assert np.all(np.abs(d_hat - d) < 1e-3 * scale)
    assert np.all(np.abs(d_ff - d) < 1e-3 * scale)
    _, early, _ = observe(lambda t: CONSTANT, 0.1)
    assert np.all(np.abs(early - CONSTANT) > 0.1 * scale)  # a first-order estimate, not a copy


def test_follows_a_ramp_with_the_lag_of_its_bandwidth() -> None:
    """d = c t: the first stage lags by c/L, the feed-forward L²/(s + L)² by 2c/L."""
    rate = np.array([1.0, -2.0, 0.5, 0.02, 0.01, -0.01])
    d, d_hat, d_ff = observe(lambda t: rate * t, 4.0)
    bw = np.array([L_F] * 3 + [L_T] * 3)
    np.testing.assert_allclose(d - d_hat, rate / bw, rtol=0.02)
    np.testing.assert_allclose(d - d_ff, 2.0 * rate / bw, rtol=0.02)


def test_on_the_ground_holds_the_level_axes_and_keeps_the_vertical_non_negative() -> None:
    _, d_hat, d_ff = observe(lambda t: CONSTANT * np.array([1, 1, -1, 1, 1, 1]), 2.0, airborne=False)
    assert np.all(d_hat[[0, 1, 3, 4, 5]] == 0.0) and np.all(d_ff[[0, 1, 3, 4, 5]] == 0.0)
    assert d_hat[2] == 0.0  # the ground's push is no disturbance
    _, heavy, _ = observe(lambda t: CONSTANT, 2.0, airborne=False)
    assert heavy[2] == pytest.approx(CONSTANT[2], rel=1e-3)  # a payload is one, on the ground too


def circle_rms(mass_scale: float, observer: bool) -> float:
    r = run_in_process(RunConfig(case="circle", mass_scale=mass_scale, observer=observer))
    m = compute_metrics(r.columns, case="circle", profile="ideal", wall_seconds=r.wall_seconds,
                        thrust_min_N=r.airframe.thrust_min_N, thrust_max_N=r.airframe.thrust_max_N)
    return float(m["rms_position_error_m"])


@pytest.mark.parametrize("mass_scale", [0.6, 2.0])
def test_no_steady_state_error_under_an_unknown_payload(mass_scale: float) -> None:
    with_observer, without = circle_rms(mass_scale, True), circle_rms(mass_scale, False)
    assert with_observer <= 1e-3  # Case 2 RMS from 15 s
    assert with_observer < 0.2 * without


@pytest.mark.parametrize("mass_scale", [0.6, 2.0])
def test_the_step_settles_without_overshoot_under_an_unknown_payload(mass_scale: float) -> None:
    """Issue 11: Case 1 within 5 s, overshoot <= 5 %, for mass x0.6 to x2.0. The light end needs
    the collective floor to follow the observed weight (docs/DESIGN.md §11.3), or z overshoots 12 %."""
    r = run_in_process(RunConfig(case="step", mass_scale=mass_scale))
    m = compute_metrics(r.columns, case="step", profile="ideal", wall_seconds=r.wall_seconds,
                        thrust_min_N=r.airframe.thrust_min_N, thrust_max_N=r.airframe.thrust_max_N)
    for channel in ("x", "y", "z", "yaw"):
        assert m[f"{channel}_settling_time_s"] is not None and m[f"{channel}_settling_time_s"] <= 5.0, channel
        assert m[f"{channel}_overshoot_pct"] <= 5.0, channel


def hold_under_push(push_N: np.ndarray, observer: bool, seconds: float = 25.0) -> tuple[np.ndarray, np.ndarray]:
    """Take off and hold 2 m above the start while a constant force pushes the airborne plant;
    returns the final position error and the observer's force estimate."""
    airframe = load_airframe()
    plant = Plant(airframe)
    ctl = AbsmcController(airframe, observer=observer)
    ref = np.zeros(12)
    ref[2] = -2.0
    n_sub = 2  # plant 1 kHz, control 500 Hz
    period = n_sub * plant.dt
    dv = push_N / airframe.mass_kg * period  # what the push adds over a control period
    dx = 0.5 * dv * period
    for _ in range(int(seconds / ctl.dt)):
        ctl.update_array(plant.measured_array(), ref, ctl.dt)
        plant.step(ctl.out[ctl.layout["motor"]], n_sub)
        if not plant.landed:
            plant.x[STATE_VEL:STATE_VEL + 3] += dv
            plant.x[0:3] += dx
    return plant.x[0:3] - ref[0:3], ctl.disturbance_estimate


def test_no_steady_state_error_under_a_constant_push() -> None:
    push = np.array([10.0, 0.0, 0.0])
    error, estimate = hold_under_push(push, True)
    error_off, estimate_off = hold_under_push(push, False)
    assert np.linalg.norm(error) < 1e-3
    assert np.linalg.norm(error_off) > 100 * np.linalg.norm(error)
    assert estimate[0] == pytest.approx(10.0, rel=0.02)
    assert np.all(estimate_off == 0.0)


def test_the_mass_estimate_finds_an_unknown_payload() -> None:
    """Hovering with mass x1.5 unknown to the controller, the observer's vertical estimate reads as m x1.5."""
    airframe = load_airframe()
    for observer, expected in ((True, 1.5 * airframe.mass_kg), (False, airframe.mass_kg)):
        plant = Plant(airframe, mass_scale=1.5)
        ctl = AbsmcController(airframe, observer=observer)
        ref = np.zeros(12)
        ref[2] = -2.0
        for _ in range(int(10.0 / ctl.dt)):
            ctl.update_array(plant.measured_array(), ref, ctl.dt)
            plant.step(ctl.out[ctl.layout["motor"]], 2)
        assert ctl.mass_estimate_kg == pytest.approx(expected, rel=0.01)


def test_off_the_kernel_never_reads_the_observer() -> None:
    """observer=False: no estimate, and the bandwidths change nothing (the feed-forward is the
    exact zero, so the law is the one before the observer; the flights are compared with the
    previous tree's bit for bit in docs/DESIGN.md §11.3)."""
    airframe = load_airframe()
    outputs = []
    for bw in (8.0, 50.0):
        gains = replace(DEFAULT, observer_bw_force=bw, observer_bw_torque=bw)
        plant = Plant(airframe, mass_scale=1.5)
        ctl = AbsmcController(airframe, gains=gains, observer=False)
        ref = np.zeros(12)
        ref[2] = -1.0
        rows = []
        for _ in range(1500):
            ctl.update_array(plant.measured_array(), ref, ctl.dt)
            rows.append(ctl.out.copy())
            plant.step(ctl.out[ctl.layout["motor"]], 2)
        assert np.all(ctl.disturbance_estimate == 0.0)
        outputs.append(np.array(rows))
    assert np.array_equal(outputs[0], outputs[1])


def test_the_paper_preset_flies_without_it() -> None:
    airframe = load_airframe()
    assert not AbsmcController(airframe, gains="paper").gains.observer
    assert AbsmcController(airframe).gains.observer
    assert not AbsmcController(airframe, observer=False).gains.observer


def test_the_cli_flags_reach_the_controller(tmp_path) -> None:
    from autopilot.main import build_parser as autopilot_parser
    from gcs_tools.orchestrator.over_link import link_commands
    from gcs_tools.orchestrator.sim_cli import build_parser, make_config
    from gcs_tools.orchestrator.stack import LockstepPlacement, StackConfig, autopilot_spec
    from octo_core.ports import StackPorts

    args = build_parser().parse_args(["demo", "step", "--in-process", "--no-observer"])
    assert make_config(args).observer is False
    assert make_config(build_parser().parse_args(["demo", "step", "--in-process"])).observer is None
    assert autopilot_parser().parse_args(["--no-observer"]).observer is False
    assert autopilot_parser().parse_args([]).observer is None
    # Over the link and through the stack the flag reaches octo-autopilot's command line.
    cfg = make_config(build_parser().parse_args(["demo", "step", "--no-observer"]))
    _, autopilot = link_commands(cfg, 4560, tmp_path, False, LockstepPlacement(None, None, 0.0))
    assert "--no-observer" in autopilot.argv()
    _, default = link_commands(replace(cfg, observer=None), 4560, tmp_path, False, LockstepPlacement(None, None, 0.0))
    assert "--no-observer" not in default.argv()
    stack = StackConfig(ports=StackPorts.free(), instance=0, observer=False)
    assert "--no-observer" in autopilot_spec(stack).argv
