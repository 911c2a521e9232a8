"""Mission executor: the paper's items are the flight core's references exactly; smooth segments
have consistent analytic derivatives; missions flown in-process reach their items and targets."""
from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from autopilot.control.references import CircleReference, StepReference
from autopilot.vehicle import segments
from autopilot.vehicle.mission import MissionItem
from gcs_inprocess import InProcessVehicle, circle_mission
from octo_core.mission_wire import MAV_CMD_OCTO_STEP

M = mavlink
NAN = math.nan


def _numeric_derivative(seg, ts: np.ndarray, h: float = 1e-5) -> tuple[np.ndarray, np.ndarray]:
    """Central differences of position/yaw and of velocity/yaw rate."""
    at = lambda t: seg.at(t)  # noqa: E731
    d1 = np.array([(at(t + h) - at(t - h)) / (2 * h) for t in ts])
    return d1[:, [0, 1, 2, 9]], d1[:, [3, 4, 5, 10]]


def _check_derivatives(seg, ts: np.ndarray) -> None:
    dpos, dvel = _numeric_derivative(seg, ts)
    ref = np.array([seg.at(t) for t in ts])
    np.testing.assert_allclose(dpos, ref[:, [3, 4, 5, 10]], atol=1e-6)
    np.testing.assert_allclose(dvel, ref[:, [6, 7, 8, 11]], atol=1e-5)


def test_quintic_matches_both_ends_and_its_derivatives() -> None:
    start = segments.packed(np.array([1.0, -2.0, -3.0]), np.array([0.4, 0.1, -0.2]), np.array([0.05, -0.1, 0.0]),
                            yaw=3.0, yaw_rate=0.2, yaw_accel=-0.1)
    seg = segments.Quintic(start, np.array([4.0, 2.0, -5.0]), -3.0, 6.0)
    np.testing.assert_allclose(seg.at(0.0), start, atol=1e-12)
    end = seg.at(6.0 - 1e-9)
    np.testing.assert_allclose(end[0:3], [4.0, 2.0, -5.0], atol=1e-7)
    np.testing.assert_allclose(end[3:9], 0.0, atol=1e-7)
    # yaw goes the short way: from 3 rad to -3 rad is +0.283 rad, not -6 rad
    assert end[9] == pytest.approx(3.0 + segments.wrap_pi(-3.0 - 3.0), abs=1e-7)
    _check_derivatives(seg, np.linspace(0.01, 5.99, 60))


def test_quintic_duration_respects_speed_and_acceleration() -> None:
    start = segments.packed(np.zeros(3))
    target = np.array([10.0, 0.0, 0.0])
    T = segments.quintic_duration(start, target, 0.0, speed=2.0, accel=1.0, yaw_rate=1.0)
    seg = segments.Quintic(start, target, 0.0, T)
    ref = np.array([seg.at(t) for t in np.linspace(0, T, 2001)])
    assert np.abs(ref[:, 3]).max() <= 2.0 + 1e-9
    assert np.abs(ref[:, 6]).max() <= 1.0 + 1e-9


def test_descent_and_loiter_circle_are_c2() -> None:
    d = segments.Descent(segments.packed(np.array([1.0, 2.0, -5.0]), yaw=0.3), speed=0.5, ramp=1.0)
    _check_derivatives(d, np.linspace(0.01, 3.0, 50))
    assert d.at(0.0)[5] == 0.0 and d.at(5.0)[5] == pytest.approx(0.5)
    loiter = segments.LoiterCircle(np.array([0.0, 0.0, -3.0]), -2.0, 1.5, speed=1.0, accel=1.5, theta0=0.4, yaw=0.0)
    ts = np.linspace(0.01, loiter.duration - 0.01, 300)
    _check_derivatives(loiter, ts)
    ref = np.array([loiter.at(t) for t in ts])
    np.testing.assert_allclose(np.hypot(ref[:, 0], ref[:, 1]), 2.0, atol=1e-12)
    np.testing.assert_allclose(loiter.at(0.0)[3:9], 0.0, atol=1e-12)
    np.testing.assert_allclose(loiter.at(loiter.duration)[3:9], 0.0, atol=1e-9)
    end_angle = math.atan2(loiter.at(loiter.duration)[1], loiter.at(loiter.duration)[0])
    assert segments.wrap_pi(end_angle - (0.4 - 2 * math.pi * 1.5)) == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize("start_down, speed", [(-5.0, 0.5), (-0.3, 0.5)])
def test_descent_to_a_known_ground_stops_at_rest_on_it(start_down: float, speed: float) -> None:
    d = segments.Descent(segments.packed(np.array([1.0, 2.0, start_down]), yaw=0.3), speed=speed, ramp=1.0,
                         ground_down=0.0)
    ts = np.linspace(0.0, d.duration + 2.0, 4001)
    ref = np.array([d.at(t) for t in ts])
    assert ref[:, 2].max() <= 1e-12  # never below the ground
    assert np.abs(ref[:, 5]).max() <= speed + 1e-12
    np.testing.assert_allclose(d.at(d.duration), segments.packed(np.array([1.0, 2.0, 0.0]), yaw=0.3), atol=1e-12)
    _check_derivatives(d, np.linspace(0.01, d.duration - 0.01, 80))
    if start_down == -0.3:  # too short for the full speed: both ramps at a lower one
        assert d.duration == pytest.approx(2.0) and np.abs(ref[:, 5]).max() == pytest.approx(0.3, rel=1e-3)


def test_octo_circle_is_the_flight_core_reference_exactly() -> None:
    v = InProcessVehicle()
    v.run(0.1)
    v.upload(circle_mission())
    assert v.commander.arm() == M.MAV_RESULT_ACCEPTED
    v.run(0.2)
    k0 = v.k
    assert v.commander.start_mission(0) == M.MAV_RESULT_ACCEPTED
    v.run(41.0)
    t = np.array(v.log_t[k0:])
    ref = np.array(v.log_ref[k0:])
    on = t - t[0] < 40.0 - 1e-9
    expected = CircleReference().sample(t[on] - t[0])
    np.testing.assert_array_equal(ref[on], expected)
    assert v.reached()[:1] == [0]


def test_octo_step_is_the_flight_core_step_up_to_float32_yaw() -> None:
    step = MissionItem(0, M.MAV_FRAME_LOCAL_NED, MAV_CMD_OCTO_STEP, 20.0, 0.0, 0.0, float(np.float32(57.29578)),
                       1.0, 1.0, -1.0)
    land = MissionItem(1, M.MAV_FRAME_LOCAL_NED, M.MAV_CMD_NAV_LAND, 0.0, 0.0, 0.0, NAN, 1.0, 1.0, 0.0)
    v = InProcessVehicle()
    v.run(0.1)
    v.upload([step, land])
    v.commander.arm()
    k0 = v.k
    v.commander.start_mission(0)
    v.run(20.5)
    t = np.array(v.log_t[k0:])
    ref = np.array(v.log_ref[k0:])
    on = t - t[0] < 20.0 - 1e-9
    expected = StepReference().sample(t[on] - t[0])
    other = [i for i in range(12) if i != 9]
    np.testing.assert_array_equal(ref[on][:, other], expected[:, other])
    # yaw: 1 rad through float32 degrees (one float32 step at 57.3 deg is 6.7e-8 rad)
    np.testing.assert_allclose(ref[on][:, 9], expected[:, 9], atol=1e-7, rtol=0)
    assert v.reached() == [0]
    pos = np.array(v.log_pos)
    assert np.linalg.norm(pos[k0 + int(19.9 / v.dt)] - [1.0, 1.0, -1.0]) < 5e-3  # settled, as Case 1
    # the landing: the reference stops at the ground (0 down), the vehicle still lands and disarms
    flying_downs = []
    for _ in range(int(20.0 / v.dt)):
        in_air = not v.commander.detector.landed  # before the tick: its reference is the landing's
        v.tick()
        if in_air:
            flying_downs.append(v.log_ref[-1][2])
        if not v.commander.armed:
            break
    assert "Landing detected" in v.texts() and "Disarmed (landed)" in v.texts()
    assert max(flying_downs) == pytest.approx(0.0, abs=1e-12)


def test_circle_mission_flown_in_process_meets_case_2_and_lands() -> None:
    v = InProcessVehicle()
    v.run(0.1)
    v.upload(circle_mission())
    v.commander.arm()
    k0 = v.k
    v.commander.start_mission(0)
    assert v.run_until(lambda: not v.commander.armed, 80.0)
    t = np.array(v.log_t) - v.log_t[k0]
    pos, ref = np.array(v.log_pos), np.array(v.log_ref)
    window = (t >= 15.0) & (t < 40.0)
    rms = math.sqrt(np.mean(np.sum((pos[window] - ref[window, 0:3]) ** 2, axis=1)))
    assert rms <= 1e-3
    assert v.reached() == [0, 1]
    texts = v.texts()
    assert "Mission complete" in texts and "Disarmed (landed)" in texts
    assert pos[-1][2] == pytest.approx(0.0, abs=1e-3)
    assert abs(pos[-1][0]) < 0.02 and abs(pos[-1][1] - 0.25) < 0.02  # NAV_LAND x/y NaN: where the circle ended


def test_waypoint_mission_is_smooth_and_reports_every_item() -> None:
    F = M.MAV_FRAME_LOCAL_NED
    items = [MissionItem(0, F, M.MAV_CMD_NAV_TAKEOFF, 0.0, 0.0, 0.0, NAN, NAN, NAN, -2.0),
             MissionItem(1, M.MAV_FRAME_MISSION, M.MAV_CMD_DO_CHANGE_SPEED, 1.0, 2.0, -1.0, 0.0, 0.0, 0.0, NAN),
             MissionItem(2, F, M.MAV_CMD_NAV_WAYPOINT, 1.0, 0.2, 0.0, 90.0, 3.0, 1.0, -3.0),
             MissionItem(3, F, M.MAV_CMD_NAV_LOITER_TIME, 1.5, 0.0, 0.0, 0.0, NAN, NAN, NAN),
             MissionItem(4, F, M.MAV_CMD_NAV_LOITER_TURNS, 1.0, 0.0, -1.0, 0.0, 3.0, 1.0, -3.0),
             MissionItem(5, M.MAV_FRAME_MISSION, M.MAV_CMD_NAV_RETURN_TO_LAUNCH, 0, 0, 0, 0, 0, 0, 0)]
    v = InProcessVehicle()
    v.run(0.1)
    v.upload(items)
    v.commander.arm()
    k0 = v.k
    v.commander.start_mission(0)
    assert v.run_until(lambda: v.commander.store.current == 2, 60.0)
    assert v.commander.speeds.cruise_speed == 2.0  # DO_CHANGE_SPEED holds for the rest of the mission
    assert v.commander.context(v.plant.measured()).settings.cruise_speed == 2.0
    assert v.run_until(lambda: not v.commander.armed, 120.0)
    assert v.reached() == [0, 1, 2, 3, 4, 5]
    assert v.commander.settings.cruise_speed == 1.0  # the parameter MIS_SPEED is untouched
    assert v.commander.speeds.cruise_speed is None  # the mode changed when the mission ended
    ref = np.array(v.log_ref[k0 + 1:])
    air = ref[:, 2] < 0.0  # after touchdown the reference is ground idle, below the vehicle
    # C2: no jumps in position, velocity or acceleration from one tick to the next
    steps = np.abs(np.diff(ref, axis=0))[air[1:] & air[:-1]]
    assert steps[:, 0:3].max() < 2.0 * v.dt * 1.01 + 1e-9
    assert steps[:, 3:6].max() < 0.02
    assert steps[:, 6:9].max() < 0.05
    pos = np.array(v.log_pos)
    assert np.linalg.norm(pos[-1][0:2]) < 0.02 and pos[-1][2] == pytest.approx(0.0, abs=1e-3)  # home


@pytest.mark.parametrize("frame", [M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                   M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT])
def test_global_frames_resolve_to_the_same_point(frame: int) -> None:
    from autopilot.vehicle.phases import target_ned
    v = InProcessVehicle()
    lat, lon, alt = v.ltp.ned_to_geodetic(np.array([3.0, -4.0, -6.0]))
    z = alt if frame in (M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT) else alt - v.ltp.home.alt_m
    item = MissionItem(0, frame, M.MAV_CMD_NAV_WAYPOINT, x=lat, y=lon, z=z)
    np.testing.assert_allclose(target_ned(item, v.ltp, np.zeros(12)), [3.0, -4.0, -6.0], atol=1e-6)
