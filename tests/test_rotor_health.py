"""The ESC-telemetry rotor fault detector (autopilot.vehicle.rotor_health) on synthetic series."""
from __future__ import annotations

import csv
import math
import re
import socket
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from autopilot.vehicle.rotor_health import HEALTHY, RECOVER_S, STALE_S, RotorHealthMonitor
from gcs_tools import vehicle as vh
from gcs_tools.fail_command import FAILURE_INJECTION_PARAM, parse_failure
from octo_core.airframe import load_airframe
from octo_core.failure_report import ESC_FAILURE_GENERIC  # (and registers ESC_INFO with the decoder)
from octo_core.faults import FAILURE_UNIT_SYSTEM_MOTOR
from octo_core.sim_link_messages import rad_s_from_rpm, rpm_from_rad_s
from processes import free_port
from test_gcs_e2e import Stack
from test_injection import watch

AIRFRAME = load_airframe()
N = AIRFRAME.n_rotors
TAU = AIRFRAME.motor_time_constant_s
CONTROL_DT = 0.002  # the link's 500 Hz exchange
ESC_EVERY = 10  # ESC_STATUS at 50 Hz
HOVER = 354.0  # rad/s, about m g / N on the paper's airframe
LATENCY_LIMIT_S = 0.100  # issue 11: detected and isolated within 100 ms


def hover_wobble(t: float) -> np.ndarray:
    """A flying command: hover with small per-rotor variations."""
    return HOVER + 15.0 * np.sin(2 * math.pi * 1.3 * t + np.arange(N))


class Motors:
    """The plant's motors as docs/DESIGN.md §10.4 has them, stepped exactly on the control grid."""

    def __init__(self, tau: float) -> None:
        self.tau = np.full(N, tau)
        self.speed = np.full(N, HOVER)
        self.fault: dict[int, tuple[str, float]] = {}

    def inject(self, rotor: int, kind: str, value: float = 1.0) -> None:
        i = rotor - 1
        if kind == "ok":
            self.fault.pop(i, None)
        else:
            self.fault[i] = (kind, self.speed[i] if kind == "stuck" else value)

    def step(self, command: np.ndarray, dt: float) -> None:
        target = command.copy()
        tau = self.tau.copy()
        for i, (kind, value) in self.fault.items():
            if kind == "off":
                target[i], tau[i] = 0.0, tau[i] or TAU
            elif kind == "slow":
                tau[i] = (tau[i] or TAU) * value
        decay = np.where(tau > 0, np.exp(-dt / np.where(tau > 0, tau, 1.0)), 0.0)
        self.speed = target + (self.speed - target) * decay
        for i, (kind, value) in self.fault.items():
            if kind == "stuck":
                self.speed[i] = value


def fly(tau: float, command_at, duration_s: float, events=(), esc_from: float = 0.0,
        esc_until: float = math.inf):
    """Run the monitor over a flight; return its changes as (t, rotor, kind) and the monitor."""
    monitor = RotorHealthMonitor(AIRFRAME)
    motors = Motors(tau)
    pending = sorted(events)
    changes = []
    for k in range(int(round(duration_s / CONTROL_DT)) + 1):
        t = k * CONTROL_DT
        while pending and pending[0][0] <= t + 1e-12:
            _, rotor, kind, value = pending.pop(0)
            motors.inject(rotor, kind, value)
        report = None
        if k % ESC_EVERY == 0 and esc_from <= t < esc_until:
            report = rad_s_from_rpm(rpm_from_rad_s(motors.speed))  # the ESC_STATUS quantisation
        command = np.clip(command_at(t), AIRFRAME.omega_min, AIRFRAME.omega_max)
        u = AIRFRAME.motor_command_from_speed(command)
        changes += [(t, rotor, kind) for rotor, kind in monitor.update(t, u, report)]
        motors.step(command, CONTROL_DT)  # the command holds until the next exchange
    return changes, monitor


def steps_and_ramps(t: float) -> np.ndarray:
    """Steps of ±150 rad/s every 0.4 s on alternate rotors, and a ramp of 400 rad/s/s on the others."""
    step = 150.0 * (int(t / 0.4) % 2)
    ramp = 100.0 * abs(((t * 4.0) % 4.0) - 2.0)  # a triangle, 0..200 rad/s
    return HOVER - 75.0 + np.where(np.arange(N) % 2 == 0, step, ramp)


@pytest.mark.parametrize("tau", [0.0, TAU], ids=["ideal", "realistic"])
@pytest.mark.parametrize("command", [hover_wobble, steps_and_ramps], ids=["hover", "steps_and_ramps"])
def test_a_healthy_motor_gives_no_alarm(tau, command):
    changes, monitor = fly(tau, command, 4.0)
    assert changes == []
    health = monitor.health(4.0)
    assert health.known and health.failed() == {}


ONSET_S = 1.013  # between two ESC samples


def fault_command(kind: str):
    """`stuck` and `slow` show only while the command moves: a step of 150 rad/s after the onset."""
    if kind == "off":
        return hover_wobble
    return lambda t: hover_wobble(t) + (150.0 if t >= ONSET_S else 0.0)


@pytest.mark.parametrize("tau", [0.0, TAU], ids=["ideal", "realistic"])
@pytest.mark.parametrize("kind,value", [("off", 1.0), ("stuck", 1.0), ("slow", 5.0)])
@pytest.mark.parametrize("rotor", range(1, N + 1))
def test_each_fault_on_each_rotor_is_isolated_within_100_ms(tau, kind, value, rotor):
    changes, monitor = fly(tau, fault_command(kind), 1.5, events=[(ONSET_S, rotor, kind, value)])
    assert [(r, k) for _, r, k in changes] == [(rotor, kind)]
    latency = changes[0][0] - ONSET_S
    assert 0.0 < latency <= LATENCY_LIMIT_S
    assert monitor.health(1.5).failed() == {rotor: kind}


def test_latency_figures():
    """The detection latency over the onset's phase within an ESC period (the report quotes it)."""
    worst = {}
    for kind, value in (("off", 1.0), ("stuck", 1.0), ("slow", 5.0)):
        for phase in np.arange(0.0, 0.020, 0.002):
            onset = 1.0 + phase
            command = hover_wobble if kind == "off" else (
                lambda t, o=onset: hover_wobble(t) + (150.0 if t >= o else 0.0))
            changes, _ = fly(TAU, command, 1.5, events=[(onset, 3, kind, value)])
            assert [(r, k) for _, r, k in changes] == [(3, kind)]
            worst[kind] = max(worst.get(kind, 0.0), changes[0][0] - onset)
    assert max(worst.values()) <= LATENCY_LIMIT_S
    print(f"worst detection latency after the onset, s: {worst}")


def test_the_slow_motor_time_constant_is_estimated():
    _, monitor = fly(TAU, fault_command("slow"), 1.5, events=[(ONSET_S, 5, "slow", 5.0)])
    assert monitor.health(1.5).tau_estimate_s[4] == pytest.approx(5 * TAU, rel=0.25)


def test_recovery_after_ok():
    changes, monitor = fly(TAU, hover_wobble, 3.0, events=[(1.0, 3, "off", 1.0), (1.5, 3, "ok", 1.0)])
    assert [(r, k) for _, r, k in changes] == [(3, "off"), (3, HEALTHY)]
    recovered_at = changes[1][0]
    assert 1.5 + RECOVER_S <= recovered_at <= 1.5 + RECOVER_S + 0.1  # the hysteresis holds, then lets go
    assert monitor.health(3.0).failed() == {}


def test_a_rotor_the_reallocation_stopped_stays_failed():
    """Once rotor 3 is out of the allocation it is commanded 0 and reports 0: no evidence of health,
    so no recovery (docs/DESIGN.md §11.4), until it is commanded again and follows."""
    def stopped_after_detection(t: float) -> np.ndarray:
        command = hover_wobble(t)
        if 1.1 <= t < 2.5:
            command[2] = 0.0
        return command

    changes, _ = fly(TAU, stopped_after_detection, 3.5, events=[(1.0, 3, "off", 1.0), (2.0, 3, "ok", 1.0)])
    assert [(r, k) for _, r, k in changes] == [(3, "off"), (3, HEALTHY)]
    assert changes[1][0] >= 2.5 + RECOVER_S  # only once exercised again, not at 2.0 + RECOVER_S


def test_no_chatter_on_a_marginal_rotor():
    """A failed rotor whose residual wanders between the clear and the failure thresholds stays
    failed (the hysteresis): one detection, no flapping."""
    monitor = RotorHealthMonitor(AIRFRAME)
    changes = []
    command = np.full(N, HOVER)
    for k in range(200):
        t = k * 0.02
        reported = command.copy()
        if 1.0 <= t < 1.1:
            reported[1] -= 2.0 * monitor.threshold
        elif t >= 1.1:
            reported[1] -= (monitor.clear_threshold + monitor.threshold) / 2 * (1.0 + 0.5 * (-1) ** k)
        changes += monitor.update(t, AIRFRAME.motor_command_from_speed(command), reported)
    assert changes == [(2, "mismatch")]
    assert monitor.health(4.0).failed() == {2: "mismatch"}


def test_missing_esc_telemetry_is_unknown_not_failed():
    changes, monitor = fly(TAU, steps_and_ramps, 2.0, esc_from=math.inf)
    assert changes == [] and not monitor.health(2.0).known
    # Telemetry that stops: unknown after STALE_S, and no alarm when it comes back.
    changes, monitor = fly(TAU, steps_and_ramps, 1.0, esc_until=0.5)
    assert changes == [] and not monitor.health(0.5 + STALE_S + 0.05).known


def test_telemetry_back_after_a_gap_gives_no_false_alarm():
    monitor = RotorHealthMonitor(AIRFRAME)
    motors = Motors(TAU)
    changes = []
    for k in range(1500):
        t = k * CONTROL_DT
        in_gap = 0.8 <= t < 1.6
        report = motors.speed.copy() if k % ESC_EVERY == 0 and not in_gap else None
        command = steps_and_ramps(t)
        changes += monitor.update(t, AIRFRAME.motor_command_from_speed(command), report)
        motors.step(command, CONTROL_DT)
    assert changes == []
    assert monitor.health(3.0 - CONTROL_DT).known


def test_stopped_motors_of_a_disarmed_vehicle_are_healthy():
    monitor = RotorHealthMonitor(AIRFRAME)
    changes = [c for k in range(500) for c in monitor.update(k * CONTROL_DT, None,
                                                             np.zeros(N) if k % ESC_EVERY == 0 else None)]
    assert changes == [] and monitor.health(1.0 - CONTROL_DT).known


def test_a_new_clock_starts_over():
    changes, monitor = fly(TAU, hover_wobble, 1.5, events=[(1.0, 3, "off", 1.0)])
    assert monitor.health(1.5).failed() == {3: "off"}
    monitor.update(0.0, AIRFRAME.motor_command_from_speed(np.full(N, HOVER)), np.full(N, HOVER))
    assert monitor.health(0.0).failed() == {}


# --- end to end: octo-sitl + octo-autopilot, rotor 3 off in flight ----------------------------

@pytest.mark.timeout(300)
def test_rotor_3_off_in_flight_reaches_the_ground_station(tmp_path) -> None:
    """A flying stack, `fail motor 3 off --enable` from the ground: the ground station gets the
    CRITICAL "Motor 3 failure: off", a SYS_STATUS with the motor-output health bit clear and an
    ESC_INFO with rotor 3's failure flags (the first ESC_INFO after healthy motors had none); the
    latency from the plant's fault onset (plant.csv fault3) to the detection is printed."""
    port = free_port(socket.SOCK_DGRAM)
    st = Stack(tmp_path, port)
    motor_bit = mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    try:
        watch(port, lambda s: s.armable, 120.0, "armable", st)
        params, _ = parse_failure(FAILURE_UNIT_SYSTEM_MOTOR, ["3", "off"])
        with vh.Vehicle(f"udpin:127.0.0.1:{port}", heartbeat=False) as v:
            v.wait_heartbeat(10.0)
            v.wait_for(lambda m: m is not None and m.get_type() == "SYS_STATUS"
                       and bool(m.onboard_control_sensors_health & motor_bit), 10.0, "healthy motors")
            v.wait_for(lambda m: m is not None and m.get_type() == "ESC_INFO" and m.index == 0
                       and m.info == 0b1111 and m.failure_flags == [0] * 4, 10.0, "ESC_INFO: healthy, online ESCs")
            v.arm()
            v.takeoff(2.0)
            v.wait_for(lambda _m: v.state.altitude_m is not None and v.state.altitude_m > 1.5, 60.0, "up")
            assert not [text for _, _, text in v.state.statustext if "Motor" in text]  # no false alarm
            v.set_param(FAILURE_INJECTION_PARAM, 1, v.param(FAILURE_INJECTION_PARAM).type)
            v.command(mavlink.MAV_CMD_INJECT_FAILURE, *params)
            v.wait_for(lambda _m: any(text == "Motor 3 failure: off" for _, _, text in v.state.statustext),
                       10.0, "the failure's STATUSTEXT")
            v.wait_for(lambda m: m is not None and m.get_type() == "SYS_STATUS"
                       and not m.onboard_control_sensors_health & motor_bit, 10.0, "SYS_STATUS motor outputs unhealthy")
            v.wait_for(lambda m: m is not None and m.get_type() == "ESC_INFO" and m.index == 0
                       and m.failure_flags == [0, 0, ESC_FAILURE_GENERIC, 0], 10.0, "ESC_INFO: rotor 3 failed")
            told = [(sev, text) for _, sev, text in v.state.statustext if text.startswith("Motor")]
            flown_on = time.monotonic() + 3.0  # the autopilot reallocated: the hover goes on
            v.wait_for(lambda _m: time.monotonic() > flown_on, 10.0, "3 s more of flight")
    finally:
        st.stop()
    assert told == [(mavlink.MAV_SEVERITY_CRITICAL, "Motor 3 failure: off")]  # once, the right rotor and kind
    detected = re.findall(r"t=(\d+\.\d+) s: motor (\d) failure: (\w+)", st.text("autopilot.err"))
    assert [(r, k) for _, r, k in detected] == [("3", "off")]
    with st.plant_log.open() as fh:
        rows = list(csv.DictReader(fh))
    onset = next(float(r["t"]) for r in rows if float(r["fault3"]) != 0.0)
    latency = float(detected[0][0]) - onset
    print(f"detection latency after the plant's onset: {latency * 1e3:.0f} ms")
    assert 0.0 < latency <= LATENCY_LIMIT_S
    # Through the stack, as in-process (docs/DESIGN.md §11.4): the takeoff to 2 m goes on where it
    # was, within cm of its vertical (the fault came during the climb, above 1.5 m).
    after = np.array([[float(r[c]) for c in ("x", "y", "z")] for r in rows if float(r["t"]) >= onset])
    assert len(after) > 1000 and not any(float(r["crashed"]) for r in rows)
    drift = np.max(np.linalg.norm(after[:, :2] - after[0, :2], axis=1))
    print(f"horizontal drift after the fault: {drift * 100:.1f} cm; height at the end {-after[-1, 2]:.3f} m")
    assert drift < 0.10 and abs(-after[-1, 2] - 2.0) < 0.05
