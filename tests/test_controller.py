"""ABSMC pieces on their own: safe output, command filter, allocation, LMA."""
from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg

from autopilot.control.absmc import STATUS_BAD_REFERENCE, STATUS_BAD_STATE, STATUS_SATURATED, AbsmcController
from autopilot.control.adaptation import lma_update
from autopilot.control.allocation import allocate, pseudo_inverses
from autopilot.control.command_filter import filter_step
from autopilot.control.gains import DEFAULT, G_GAMMA0, PAPER, preset
from autopilot.control.references import CircleReference, HoldReference, Reference, StepReference, sample_trajectory
from octo_core.airframe import load_airframe
from octo_core.state import VehicleState

AF = load_airframe()
HOVER = AF.hover_thrust_per_rotor_N


def hover_state(altitude: float = 5.0) -> VehicleState:
    return VehicleState(position_ned=np.array([0.0, 0.0, -altitude]))


def test_hover_reference_at_hover_gives_equal_hover_thrusts() -> None:
    ctl = AbsmcController(AF)
    for _ in range(50):
        out = ctl.update(hover_state(), HoldReference(position=(0.0, 0.0, -5.0)).at(0.0))
    np.testing.assert_allclose(out.thrusts_N, HOVER, rtol=1e-9)
    np.testing.assert_allclose(out.wrench, [AF.mass_kg * AF.gravity, 0, 0, 0], atol=1e-9)
    assert out.status == 0
    omega = np.sqrt(HOVER / AF.thrust_coefficient)
    np.testing.assert_allclose(out.motor_commands, omega / AF.omega_max, rtol=1e-9)


@pytest.mark.parametrize("field,value", [
    ("position_ned", np.array([np.nan, 0.0, -5.0])),
    ("velocity_ned", np.array([0.0, np.inf, 0.0])),
    ("quaternion", np.array([0.0, 0.0, 0.0, 0.0])),
    ("body_rates", np.array([0.0, 0.0, 1e6])),
    ("position_ned", np.array([1e9, 0.0, 0.0])),
])
def test_bad_state_gives_the_documented_safe_output_and_keeps_memory(field: str, value: np.ndarray) -> None:
    ref = StepReference().at(1.0)
    clean, probe = AbsmcController(AF), AbsmcController(AF)
    for _ in range(20):
        clean.update(hover_state(), ref)
        probe.update(hover_state(), ref)
    bad = hover_state()
    setattr(bad, field, value)
    out = probe.update(bad, ref)
    assert out.status & STATUS_BAD_STATE
    np.testing.assert_allclose(out.thrusts_N, HOVER)
    assert np.all(np.isfinite(out.motor_commands))
    # the bad sample left no trace: both controllers continue identically
    a, b = clean.update(hover_state(), ref), probe.update(hover_state(), ref)
    np.testing.assert_array_equal(a.thrusts_N, b.thrusts_N)


def test_bad_reference_holds_the_last_good_one() -> None:
    ctl = AbsmcController(AF)
    good = HoldReference(position=(0.0, 0.0, -5.0)).at(0.0)
    ctl.update(hover_state(), good)
    bad = Reference(position=np.array([np.nan, 0.0, -5.0]))
    out = ctl.update(hover_state(), bad)
    assert out.status & STATUS_BAD_REFERENCE
    assert np.all(np.isfinite(out.thrusts_N))
    np.testing.assert_allclose(out.thrusts_N, HOVER, rtol=1e-6)


def test_random_garbage_never_produces_nan_or_out_of_limit_thrust() -> None:
    rng = np.random.default_rng(1)
    ctl = AbsmcController(AF)
    for _ in range(2000):
        meas = rng.normal(0, 1, 13) * rng.choice([1e-3, 1, 10, 1e3, 1e12], 13)
        if rng.random() < 0.1:
            meas[rng.integers(13)] = rng.choice([np.nan, np.inf, -np.inf])
        ref = rng.normal(0, 1, 12) * rng.choice([1, 10, 1e6], 12)
        ctl.update_array(meas, ref, 0.002)
        thr = ctl.out[ctl.layout["thrusts"]]
        assert np.all(np.isfinite(ctl.out))
        assert np.all(thr >= AF.thrust_min_N - 1e-9) and np.all(thr <= AF.thrust_max_N + 1e-9)


@pytest.mark.parametrize("zeta", [0.7, 1.0, 1.4])
def test_command_filter_is_the_exact_discretisation(zeta: float) -> None:
    wn, dt, target = 40.0, 0.002, 0.3
    a = np.array([[0.0, 1.0], [-wn * wn, -2 * zeta * wn]])
    phi = scipy.linalg.expm(a * dt)
    state = np.array([0.05, -0.4])
    expected = state - [target, 0.0]
    for _ in range(100):
        acc = filter_step(state, 0, target, wn, zeta, dt)
        expected = phi @ expected
    np.testing.assert_allclose(state - [target, 0.0], expected, atol=1e-12)
    assert acc == pytest.approx(-wn * wn * expected[0] - 2 * zeta * wn * expected[1])


class TestAllocation:
    B = np.ascontiguousarray(AF.effectiveness())
    Bp, B3p = pseudo_inverses(B)
    lo, hi = np.full(8, AF.thrust_min_N), np.full(8, AF.thrust_max_N)

    def run(self, w: np.ndarray) -> tuple[np.ndarray, bool]:
        x = np.zeros(8)
        sat = allocate(np.asarray(w, float), self.B, self.Bp, self.B3p, self.lo, self.hi, x)
        return x, sat

    def test_inside_limits_is_the_min_norm_split(self) -> None:
        w = np.array([35.0, 0.3, -0.2, 0.05])
        x, sat = self.run(w)
        assert not sat
        np.testing.assert_allclose(x, self.Bp @ w)

    def test_saturation_is_redistributed_in_the_null_space(self) -> None:
        # the min-norm split drives rotors 1, 2 negative; T1 = T2 = 0, T5 = T6 = 3 and
        # 1 N on the others gives the same wrench inside the limits
        w = np.array([10.0, 1.2, 0.0, 0.0])
        assert (self.Bp @ w).min() < 0
        x, sat = self.run(w)
        assert sat
        assert x.min() >= 0 and x.max() <= AF.thrust_max_N
        np.testing.assert_allclose(self.B @ x, w, atol=1e-6)

    def test_yaw_is_given_up_first(self) -> None:
        w = np.array([70.0, 0.5, 0.0, 0.6])  # near full collective: no room for this yaw torque
        x, sat = self.run(w)
        assert sat and x.min() >= 0 and x.max() <= AF.thrust_max_N + 1e-12
        got = self.B @ x
        np.testing.assert_allclose(got[:3], w[:3], atol=1e-3)
        assert abs(got[3]) < abs(w[3])


def _lma(s_seq: np.ndarray, gate: bool = True) -> np.ndarray:
    gains = DEFAULT.pack()
    gam = gains[G_GAMMA0:G_GAMMA0 + 6].copy()
    hist = np.zeros((6, 256))
    n = 0
    for s in s_seq:
        n = lma_update(gam, s, hist, n, gains, 0.002, gate)
    return gam


def test_lma_raises_gamma_under_a_persistent_sliding_error_and_not_under_white_noise() -> None:
    nominal = DEFAULT.pack()[G_GAMMA0:G_GAMMA0 + 6]
    persistent = np.tile([0.05, 0, 0, 0, 0.05, 0], (1000, 1))
    noise = np.random.default_rng(0).normal(0, 0.05, (1000, 6))
    g_persistent, g_noise = _lma(persistent), _lma(noise)
    assert g_persistent[0] > nominal[0] + 5 and g_persistent[4] > nominal[4] + 5
    assert g_persistent[1] == pytest.approx(nominal[1])
    assert np.all(g_noise < nominal + 0.2 * (g_persistent.max() - nominal.min()))


def test_lma_gate_closed_only_leaks_back_to_nominal() -> None:
    nominal = DEFAULT.pack()[G_GAMMA0:G_GAMMA0 + 6]
    gains = DEFAULT.pack()
    gam = nominal + 5.0
    hist = np.zeros((6, 256))
    for _ in range(5000):  # 10 s at 500 Hz with a large persistent s but the gate shut
        lma_update(gam, np.full(6, 0.1), hist, 256, gains, 0.002, False)
    np.testing.assert_allclose(gam, nominal + 5.0 * math.exp(-DEFAULT.lma_leak * 10.0), rtol=1e-2)


def test_adaptation_can_be_switched_off() -> None:
    ctl = AbsmcController(AF, adapt=False)
    ref = StepReference().at(1.0)
    for _ in range(500):
        out = ctl.update(hover_state(), ref)
    np.testing.assert_array_equal(out.gammas, DEFAULT.gamma)


def test_paper_preset_is_eq47_resized() -> None:
    assert preset("paper") is PAPER
    assert PAPER.A == (2,) * 6 and PAPER.Lambda == (1,) * 6 and PAPER.gamma == (0.5,) * 6
    assert PAPER.lma_lambda == 0.1 and PAPER.A3 == 2.0 and PAPER.epsilon == 0.0
    with pytest.raises(ValueError, match="unknown gain preset"):
        preset("nope")


def test_references_have_consistent_analytic_derivatives() -> None:
    circle = CircleReference(radius=0.4, period=7.0, altitude=3.0)
    ts = np.linspace(0, 10, 2001)
    rows = sample_trajectory(circle, ts)
    np.testing.assert_allclose(rows[5], circle.at(float(ts[5])).as_array())
    h = ts[1] - ts[0]
    np.testing.assert_allclose(np.gradient(rows[:, 0], h)[1:-1], rows[1:-1, 3], atol=1e-4)
    np.testing.assert_allclose(np.gradient(rows[:, 3], h)[1:-1], rows[1:-1, 6], atol=1e-4)
    assert rows[0, 1] == pytest.approx(0.4) and rows[0, 2] == -3.0
    step = StepReference(x=2.0, t0=1.0)
    assert step.at(0.5).position[0] == 0.0 and step.at(1.0).position[0] == 2.0
    np.testing.assert_array_equal(sample_trajectory(step, np.array([0.5, 1.5]))[:, 0], [0.0, 2.0])


def test_saturation_is_flagged_at_full_demand() -> None:
    ctl = AbsmcController(AF)
    out = ctl.update(hover_state(), Reference(position=np.array([0.0, 0.0, -50.0]), yaw=3.0))
    assert out.status & STATUS_SATURATED
    assert out.thrusts_N.max() <= AF.thrust_max_N
