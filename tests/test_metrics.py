"""Metrics from synthetic signals whose answers are known in closed form."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from gcs_tools.runs.metrics import CHATTER_CUTOFF_HZ, compute_metrics, motor_command_spectrum, write_metrics
from octo_core.timeseries import TIMESERIES_COLUMNS

DT = 1e-3
T_MAX = 9.8


def base_columns(duration: float = 20.0) -> dict[str, np.ndarray]:
    """All contract columns, at rest on target (zero error), hover thrust 4 N."""
    t = np.arange(int(round(duration / DT)) + 1) * DT
    c = {name: np.zeros_like(t) for name in TIMESERIES_COLUMNS}
    c["t"] = t
    for i in range(1, 9):
        c[f"T{i}"] = np.full_like(t, 4.0)
    return c


def metrics(c: dict[str, np.ndarray], case: str = "step", **kw: object) -> dict:
    args = dict(case=case, profile="ideal", wall_seconds=0.5, thrust_min_N=0.0, thrust_max_N=T_MAX)
    args.update(kw)
    return compute_metrics(c, **args)


def second_order_step(t: np.ndarray, zeta: float, wn: float) -> np.ndarray:
    """Unit step response of wn² / (s² + 2 zeta wn s + wn²), underdamped."""
    wd = wn * math.sqrt(1 - zeta**2)
    return 1 - np.exp(-zeta * wn * t) / math.sqrt(1 - zeta**2) * np.sin(wd * t + math.acos(zeta))


def test_first_order_step_settles_at_tau_ln50_in_every_channel() -> None:
    tau = 0.7
    c = base_columns()
    t = c["t"]
    approach = 1 - np.exp(-t / tau)
    c["x_ref"][:] = 1.0
    c["x"] = approach
    c["y_ref"][:] = -2.0  # a step downwards
    c["y"] = -2.0 * approach
    c["z_ref"][:] = -3.0  # altitude 3 m (NED z down)
    c["z"] = -3.0 * approach
    c["yaw_ref"][:] = 1.0
    c["yaw"] = approach
    m = metrics(c)
    for ch in ("x", "y", "z", "yaw"):
        assert m["channels"][ch]["kind"] == "step"
        assert m[f"{ch}_settling_time_s"] == pytest.approx(tau * math.log(50), abs=1e-5)
        assert m[f"{ch}_overshoot_pct"] == 0.0
        assert m[f"{ch}_settling_time_s"] == m["channels"][ch]["settling_time_s"]
    # steady-state error: mean of step * exp(-t/tau) over the last second
    last = t >= t[-1] - 1.0
    assert m["y_steady_state_error"] == pytest.approx(2.0 * np.mean(np.exp(-t[last] / tau)), rel=1e-9)
    assert m["z_final_abs_error"] == pytest.approx(3.0 * math.exp(-t[-1] / tau), rel=1e-9)


@pytest.mark.parametrize("zeta", [0.3, 0.5, 0.7])
def test_second_order_overshoot_matches_closed_form(zeta: float) -> None:
    c = base_columns()
    y = second_order_step(c["t"], zeta, wn=4.0)
    c["x_ref"][:] = 2.0
    c["x"] = 2.0 * y
    c["z_ref"][:] = -2.0  # same shape in altitude
    c["z"] = -2.0 * y
    c["yaw_ref"][:] = -0.5  # a negative step: overshoot is below the reference
    c["yaw"] = -0.5 * y
    expected = 100 * math.exp(-zeta * math.pi / math.sqrt(1 - zeta**2))
    m = metrics(c)
    for ch in ("x", "z", "yaw"):
        assert m[f"{ch}_overshoot_pct"] == pytest.approx(expected, abs=1e-3)
        ts = m[f"{ch}_settling_time_s"]
        # the last time the error leaves the 2 % band: inside from then on, outside just before
        err = np.abs(y - 1.0)
        after = c["t"] > ts + 2 * DT
        assert np.all(err[after] <= 0.02)
        assert np.any(err[(c["t"] < ts) & (c["t"] > ts - 0.05)] > 0.02)


def test_step_applied_later_is_timed_from_the_step() -> None:
    tau, t0 = 0.5, 2.0
    c = base_columns()
    t = c["t"]
    after = t >= t0
    c["x_ref"][after] = 1.0
    c["x"][after] = 1 - np.exp(-(t[after] - t0) / tau)
    m = metrics(c)
    assert m["channels"]["x"]["step_start_s"] == pytest.approx(t0)
    assert m["x_settling_time_s"] == pytest.approx(tau * math.log(50), abs=1e-5)


def test_never_settling_channel_gives_null_and_valid_json(tmp_path) -> None:
    c = base_columns()
    c["x_ref"][:] = 1.0
    c["x"] = 1.0 - np.exp(-c["t"]) + 0.1 * np.sin(2 * np.pi * c["t"])  # keeps oscillating ±10 %
    c["y"][-50:] = np.nan  # a broken tail: undefined, not zero
    m = metrics(c)
    assert m["x_settling_time_s"] is None
    path = write_metrics(tmp_path / "metrics.json", m)
    loaded = json.loads(path.read_text())  # strict JSON: no NaN tokens
    assert loaded["x_settling_time_s"] is None
    assert loaded["channels"]["x"]["settling_time_s"] is None
    assert loaded["y_steady_state_error"] is None
    assert loaded["y_settling_time_s"] is None
    assert "NaN" not in path.read_text()


def test_yaw_error_is_wrapped_across_pi() -> None:
    tau = 0.4
    c = base_columns()
    t = c["t"]
    # from 3.5 rad (printed as 3.5 - 2 pi) down to 3.0 rad: a 0.5 rad step, not 5.8 rad
    raw = 3.0 + 0.5 * np.exp(-t / tau)
    c["yaw"] = (raw + np.pi) % (2 * np.pi) - np.pi
    c["yaw_ref"][:] = 3.0
    m = metrics(c)
    assert m["max_yaw_error_rad"] == pytest.approx(0.5, abs=1e-9)
    assert m["channels"]["yaw"]["scale"] == pytest.approx(0.5, abs=1e-9)
    assert m["yaw_settling_time_s"] == pytest.approx(tau * math.log(50), abs=1e-5)
    assert m["yaw_final_abs_error"] < 1e-12


def test_tracking_and_regulation_channels() -> None:
    tau = 1.2
    c = base_columns(40.0)
    t = c["t"]
    w = 2 * np.pi / 10
    c["x_ref"] = 0.25 * np.sin(w * t)
    c["x"] = c["x_ref"] + 0.1 * np.exp(-t / tau)
    c["yaw"] = 2e-4 * np.sin(t)  # yaw ref stays 0
    m = metrics(c, case="circle")
    x = m["channels"]["x"]
    assert x["kind"] == "tracking"
    assert x["band"] == pytest.approx(0.02 * 0.5, rel=1e-6)  # 2 % of the peak-to-peak
    assert x["settling_time_s"] == pytest.approx(tau * math.log(10), abs=1e-5)
    assert x["overshoot_pct"] == pytest.approx(100 * 0.1 / 0.5, rel=1e-6)
    yaw = m["channels"]["yaw"]
    assert yaw["kind"] == "regulation"
    assert yaw["band"] == pytest.approx(1e-3)
    assert yaw["settling_time_s"] == 0.0
    assert yaw["overshoot_pct"] == pytest.approx(100 * 2e-4 / 0.05, rel=1e-3)
    assert m["max_yaw_error_rad"] == pytest.approx(2e-4, rel=1e-3)


def test_rms_position_error_uses_the_settle_window() -> None:
    c = base_columns()
    t = c["t"]
    late = t >= 10.0
    c["x"][~late] = 5.0  # large error before the window: ignored
    c["x"][late] = 3e-3
    c["z"][late] = -4e-3
    assert metrics(c)["rms_position_error_m"] == pytest.approx(5e-3, rel=1e-9)
    assert metrics(c)["settle_window_start_s"] == 10.0
    assert metrics(c, case="circle")["settle_window_start_s"] == 15.0
    assert metrics(c, settle_window_start_s=5.0)["rms_position_error_m"] > 1.0
    assert metrics(c, settle_window_start_s=25.0)["rms_position_error_m"] is None
    with pytest.raises(ValueError, match="settle_window_start_s"):
        metrics(c, case="hover")


def test_chatter_of_a_square_wave_counts_the_last_half_only() -> None:
    c = base_columns()
    n = len(c["t"])
    k = np.arange(n)
    rng = np.random.default_rng(1)
    for i in range(1, 9):
        thrust = 4.0 + 0.05 * (-1.0) ** (k // 2)  # period of 4 steps: a 0.1 N jump every 2 steps
        thrust[: n // 2] = 4.0 + rng.normal(0.0, 1.0, n // 2)  # loud first half, not counted
        c[f"T{i}"] = thrust
    m = metrics(c)
    assert m["chatter_N"] == pytest.approx(0.1 / 2, rel=1e-3)
    c_const = base_columns()
    assert metrics(c_const)["chatter_N"] == 0.0


LOW_HZ, HIGH_HZ = 2.3, 37.7  # either side of the cut-off, off the spectrum's bins
AMPLITUDE = 0.1


def sine(t: np.ndarray, hz: float) -> np.ndarray:
    return AMPLITUDE * np.sin(2 * np.pi * hz * t + 0.3)


def test_motor_spectrum_of_sines_below_and_above_the_cutoff_in_the_last_half() -> None:
    assert LOW_HZ < CHATTER_CUTOFF_HZ < HIGH_HZ
    c = base_columns()
    t = c["t"]
    first_half = t < 10.0
    for i in range(1, 9):
        c[f"u{i}"] = 0.5 + sine(t, LOW_HZ)
    c["u1"][first_half] += sine(t[first_half], HIGH_HZ)  # loud up high in the first half: not counted
    c["u2"] = 0.5 + sine(t, HIGH_HZ)
    c["u3"] = 0.5 + sine(t, LOW_HZ) + sine(t, HIGH_HZ)  # equal power either side
    c["u4"] = np.full_like(t, 0.5)  # does not move: no power anywhere
    m = metrics(c)
    spectrum = m["motor_spectrum"]
    assert spectrum["cutoff_hz"] == CHATTER_CUTOFF_HZ
    assert spectrum["sample_rate_hz"] == pytest.approx(1 / DT)
    assert spectrum["window_s"] == pytest.approx([10.0, 20.0])
    fraction, rms = spectrum["hf_power_fraction"], spectrum["hf_rms"]
    assert len(fraction) == len(rms) == 8
    assert fraction[0] < 1e-4 and rms[0] < 1e-3 * AMPLITUDE
    assert fraction[1] > 1 - 1e-4
    assert rms[1] == pytest.approx(AMPLITUDE / math.sqrt(2), rel=1e-2)  # a sine's RMS
    assert fraction[2] == pytest.approx(0.5, abs=1e-2)
    assert rms[2] == pytest.approx(AMPLITUDE / math.sqrt(2), rel=1e-2)
    assert fraction[3] == 0.0 and rms[3] == 0.0
    assert all(f < 1e-4 for f in fraction[4:])
    assert m["chatter_hf_fraction"] == max(fraction)
    assert m["chatter_hf_rms"] == max(rms)


@pytest.mark.parametrize("rate_hz", [500.0, 50.0])  # the control rate, and the zenoh recording's
def test_motor_spectrum_at_the_rates_the_series_come_at(rate_hz: float) -> None:
    t = np.arange(int(20 * rate_hz)) / rate_hz
    high_hz = 0.4 * rate_hz if rate_hz < 2 * HIGH_HZ else HIGH_HZ  # below this rate's Nyquist
    spectrum = motor_command_spectrum(t, np.column_stack([sine(t, LOW_HZ), sine(t, high_hz)]))
    assert spectrum is not None
    assert spectrum["resolution_hz"] == pytest.approx(0.5)
    low, high = spectrum["hf_power_fraction"]
    assert low < 1e-4
    assert high > 1 - 1e-4


def test_motor_spectrum_is_null_when_the_series_cannot_show_it(tmp_path) -> None:
    slow = np.arange(200) / 15.0  # Nyquist 7.5 Hz, below the cut-off
    assert motor_command_spectrum(slow, np.column_stack([sine(slow, LOW_HZ)])) is None
    m = metrics(base_columns())  # no u columns
    assert m["motor_spectrum"] is None and m["chatter_hf_fraction"] is None and m["chatter_hf_rms"] is None
    loaded = json.loads(write_metrics(tmp_path / "metrics.json", m).read_text())
    assert loaded["motor_spectrum"] is None

def test_saturated_fraction_and_thrust_range() -> None:
    c = base_columns()
    n = len(c["t"])
    c["T1"][: n // 4] = T_MAX  # at the top limit
    c["T3"][n // 4: n // 4 + n // 10] = 0.0  # at the bottom limit
    c["T5"][n // 2: n // 2 + n // 20] = T_MAX * (1 - 0.5e-6)  # within the 1e-6 tolerance
    c["T6"][-n // 20:] = T_MAX * (1 - 5e-6)  # close, but not saturated
    m = metrics(c)
    assert m["saturated_fraction"] == (n // 4 + n // 10 + n // 20) / n
    assert m["thrust_max_N"] == T_MAX
    assert m["thrust_min_N"] == 0.0
    assert m["thrust_limit_max_N"] == T_MAX


def test_tilt_attitude_timing_and_real_time_factor() -> None:
    c = base_columns(10.0)
    c["roll"][5000] = 0.3
    c["pitch"][5000] = -0.4
    c["roll"][-1] = -0.002
    c["pitch"][-1] = 0.001
    m = metrics(c, wall_seconds=0.25)
    assert m["max_tilt_deg"] == pytest.approx(math.degrees(math.acos(math.cos(0.3) * math.cos(0.4))))
    assert m["final_abs_roll_rad"] == pytest.approx(0.002)
    assert m["final_abs_pitch_rad"] == pytest.approx(0.001)
    assert m["sim_seconds"] == pytest.approx(10.0)
    assert m["real_time_factor"] == pytest.approx(40.0)
    assert metrics(c, wall_seconds=0.0)["real_time_factor"] is None
    assert m["case"] == "step" and m["profile"] == "ideal"


def test_too_short_series_is_an_error() -> None:
    c = {k: v[:1] for k, v in base_columns().items()}
    with pytest.raises(ValueError, match="two samples"):
        metrics(c)


def _step_flight_with_landing() -> dict[str, np.ndarray]:
    """A perfect flight as `record --until-landed` sees it: 1 s ground idle, OCTO_STEP to 1 m at t = 1 s,
    held 20 s, NAV_LAND's descent to rest at the ground, touchdown, 1 s of ground idle (the reference
    GROUND_PUSH_M below the vehicle) until disarm, and `landed` from a 1 Hz stream, late."""
    from autopilot.vehicle.segments import Descent, packed
    c = base_columns(27.0)
    t = c["t"]
    descent = Descent(packed(np.array([1.0, 1.0, -1.0])), speed=0.5, ramp=1.0, ground_down=0.0)
    land_t0, touchdown = 21.0, 21.0 + descent.duration + 0.5
    step = (t >= 1.0) & (t < land_t0)
    landing = (t >= land_t0) & (t < touchdown)
    for ch in ("x", "y"):
        c[f"{ch}_ref"] = np.where(step | landing, 1.0, 0.0)
    c["z_ref"] = np.where(step, -1.0, 0.5)  # ground idle before and after
    c["z_ref"][landing] = [descent.at(tk - land_t0)[2] for tk in t[landing]]
    for ch in ("x", "y", "z"):
        c[ch] = np.where(step | landing, c[f"{ch}_ref"], 0.0)
    c["x"][t >= touchdown], c["y"][t >= touchdown] = 1.0, 1.0
    c["landed"] = np.where((t < 1.5) | (t >= touchdown + 1.4), 1.0, 0.0)
    return c


def test_a_perfect_step_flight_with_its_landing_and_ground_idle_is_perfect() -> None:
    m = metrics(_step_flight_with_landing())
    assert m["rms_position_error_m"] == 0.0
    assert m["z_settling_time_s"] == 0.0 and m["z_steady_state_error"] == 0.0
    ph = m["phases"]
    assert ph["takeoff"]["start_s"] is None and ph["takeoff"]["duration_s"] == 0.0
    assert ph["mission"]["start_s"] == pytest.approx(1.0) and ph["mission"]["end_s"] == pytest.approx(21.0, abs=2 * DT)
    assert ph["landing"]["start_s"] == pytest.approx(21.0, abs=2 * DT)
    assert ph["landing"]["end_s"] == pytest.approx(24.5, abs=2 * DT)  # touchdown: the reference leaves the ground
    assert ph["landing"]["min_reference_height_m"] == pytest.approx(0.0, abs=1e-12)
    assert ph["landing"]["rms_position_error_m"] == 0.0
    assert m["rms_window_s"] == pytest.approx([11.0, 21.0 - DT], abs=2 * DT)


def test_a_smooth_climb_is_the_takeoff_and_the_settle_window_counts_from_the_mission() -> None:
    from autopilot.vehicle.segments import Quintic, packed
    c = base_columns(20.0)
    t = c["t"]
    climb = Quintic(packed(np.zeros(3)), np.array([0.0, 0.0, -2.5]), 0.0, 4.0)
    c["z_ref"] = np.array([climb.at(tk)[2] for tk in t])
    c["z"] = c["z_ref"].copy()
    c["x"][t >= 4.0] = 1e-3  # a 1 mm error in the mission only
    m = metrics(c, settle_window_start_s=5.0)
    assert m["phases"]["takeoff"]["start_s"] == 0.0
    assert m["phases"]["takeoff"]["end_s"] == pytest.approx(4.0, abs=2 * DT)
    assert m["phases"]["takeoff"]["rms_position_error_m"] == 0.0
    assert m["phases"]["landing"]["start_s"] is None  # the run ends in the air
    assert m["phases"]["mission"]["end_s"] == pytest.approx(20.0)
    assert m["rms_window_s"][0] == pytest.approx(9.0, abs=2 * DT)
    assert m["rms_position_error_m"] == pytest.approx(1e-3)


def test_the_phase_line_names_each_phase_and_the_landing_floor() -> None:
    from gcs_tools.runs.metrics import describe_phases
    line = describe_phases(metrics(_step_flight_with_landing()))
    assert line.startswith("phases: takeoff -;  mission 1.00-21.00 s RMS 0.000e+00 m;  landing 21.00-24.50 s")
    assert line.endswith("lowest reference 0.000 m above the ground")
