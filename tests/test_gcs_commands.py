"""Command protocol and Commander: an ACK every time, idempotent handling, pre-arm checks, modes,
the PX4 mode encoding, requests and intervals, offboard and the link failsafes."""
from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from autopilot.gcs.commands import CommandHandler
from autopilot.gcs.link import EndpointConfig, GcsLink
from autopilot.gcs.peer import Peer
from autopilot.gcs.telemetry import CAPABILITIES, StreamScheduler, Telemetry, control_intervals
from autopilot.vehicle.modes import FlightMode, base_mode, mode_from_custom, mode_from_do_set_mode
from gcs_inprocess import InProcessVehicle, circle_mission

M = mavlink
NAN = math.nan
GCS = Peer("ep0", 255, 190)


class Bench:
    """An in-process vehicle with a CommandHandler whose answers are collected."""

    def __init__(self) -> None:
        self.v = InProcessVehicle()
        self.c = self.v.commander
        self.out: list[M.MAVLink_message] = []
        self.telemetry = Telemetry(self.c, self.v.ltp, 1)
        self.schedulers = {"ep0": StreamScheduler(control_intervals(10.0))}
        self.handler = CommandHandler(self.c, self.telemetry, self.schedulers, lambda p, m: self.out.append(m),
                                      1, 1, clock=self.v.clock)
        self.v.run(0.2)

    def long(self, command: int, *params: float, target=(1, 1)) -> list[M.MAVLink_message]:
        p = list(params) + [0.0] * (7 - len(params))
        self.out.clear()
        self.handler.handle(M.MAVLink_command_long_message(*target, command, 0, *p), GCS)
        return list(self.out)

    def result(self, command: int, *params: float) -> int:
        out = self.long(command, *params)
        acks = [m for m in out if m.get_type() == "COMMAND_ACK"]
        assert len(acks) == 1 and acks[0].command == command
        assert (acks[0].target_system, acks[0].target_component) == (GCS.sysid, GCS.compid)
        return acks[0].result

    def later(self, seconds: float = 3.0) -> None:
        """Let the dedup window pass (wall clock), then one more tick so that the state is fresh."""
        self.v.clock.advance(seconds)
        self.v.run(0.01)


def test_px4_mode_encoding() -> None:
    assert FlightMode.AUTO_MISSION.custom_mode == 4 << 16 | 4 << 24 == 67371008  # MAVProxy shows Mode(67371008)
    assert FlightMode.AUTO_LOITER.custom_mode == 4 << 16 | 3 << 24
    assert FlightMode.AUTO_LAND.custom_mode == 4 << 16 | 6 << 24
    assert FlightMode.AUTO_TAKEOFF.custom_mode == 4 << 16 | 2 << 24
    assert FlightMode.AUTO_RTL.custom_mode == 4 << 16 | 5 << 24
    assert FlightMode.OFFBOARD.custom_mode == 6 << 16
    assert FlightMode.POSCTL.custom_mode == 3 << 16
    for mode in FlightMode:
        assert mode_from_custom(mode.custom_mode) == mode
        assert mode_from_do_set_mode(float(mode.custom_mode), 0.0) == mode  # p2 >= 65536: full custom_mode
        assert mode_from_do_set_mode(*map(float, mode.value)) == mode
    assert mode_from_do_set_mode(4.0, 0.0) == FlightMode.AUTO_LOITER
    assert mode_from_do_set_mode(1.0, 0.0) is None  # MANUAL: no sticks here
    assert mode_from_custom(3) is None  # ArduCopter's AUTO number is not a PX4 mode
    b = base_mode(True, FlightMode.AUTO_MISSION)
    assert b & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and b & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert b & M.MAV_MODE_FLAG_AUTO_ENABLED
    assert not base_mode(False, FlightMode.OFFBOARD) & (M.MAV_MODE_FLAG_SAFETY_ARMED | M.MAV_MODE_FLAG_AUTO_ENABLED)


def test_every_command_is_acked_and_unknown_is_unsupported() -> None:
    b = Bench()
    assert b.result(M.MAV_CMD_DO_SET_SERVO, 1, 1500) == M.MAV_RESULT_UNSUPPORTED
    assert b.result(M.MAV_CMD_PREFLIGHT_CALIBRATION) == M.MAV_RESULT_UNSUPPORTED
    assert b.result(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_GIMBAL_MANAGER_INFORMATION) == M.MAV_RESULT_DENIED
    assert b.long(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, target=(2, 1)) == []  # another system's
    assert b.long(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, target=(1, 154)) == []  # another component's
    out = b.long(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, target=(0, 0))  # broadcast
    assert out[0].get_type() == "COMMAND_ACK"
    b.out.clear()
    b.handler.handle(M.MAVLink_command_int_message(1, 1, 0, 12345, 0, 0, 0, 0, 0, 0, 0, 0, 0), GCS)
    assert b.out[0].result == M.MAV_RESULT_UNSUPPORTED and b.out[0].command == 12345


def test_arm_is_idempotent_and_resends_are_not_reexecuted() -> None:
    b = Bench()
    b.v.upload(circle_mission())
    assert b.result(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert b.result(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert b.c.armed
    assert b.result(M.MAV_CMD_MISSION_START, 0, 0) == M.MAV_RESULT_ACCEPTED
    b.v.run(3.0)
    t_item = b.c.executor.program.phase.t0
    assert b.result(M.MAV_CMD_MISSION_START, 0, 0) == M.MAV_RESULT_ACCEPTED  # a resend
    b.later()
    assert b.result(M.MAV_CMD_MISSION_START, 0, 0) == M.MAV_RESULT_ACCEPTED  # not a resend, same item flown
    b.v.run(0.1)
    assert b.c.executor.program.phase.t0 == t_item  # the circle did not restart
    acks = [r for c, r in b.handler.acks]
    assert len(acks) == 5


def test_prearm_checks_and_force() -> None:
    b = Bench()
    b.c.set_mode(FlightMode.AUTO_LOITER)
    b.v.clock.advance(1.0)  # the state is no longer fresh (no tick for 1 s of wall time)
    assert b.result(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_TEMPORARILY_REJECTED
    assert any("no fresh state" in m.text for m in b.c.outbox if m.get_type() == "STATUSTEXT")
    b.v.run(0.1)
    assert b.c.prearm_failures() == []
    b.c.mode = FlightMode.AUTO_MISSION  # mission mode with no mission
    b.later()
    assert b.result(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_TEMPORARILY_REJECTED
    b.later()
    assert b.result(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196) == M.MAV_RESULT_ACCEPTED  # forced
    assert b.c.armed


def test_takeoff_with_mavsdk_nan_params_then_land_and_disarm() -> None:
    b = Bench()
    assert b.result(M.MAV_CMD_NAV_TAKEOFF, NAN, NAN, NAN, NAN, NAN, NAN, 3.0) == M.MAV_RESULT_DENIED  # disarmed
    b.later()
    assert b.result(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    b.later()
    assert b.result(M.MAV_CMD_NAV_TAKEOFF, NAN, NAN, NAN, NAN, NAN, NAN, 3.0) == M.MAV_RESULT_ACCEPTED
    assert b.c.mode == FlightMode.AUTO_TAKEOFF
    assert b.v.run_until(lambda: b.c.mode == FlightMode.AUTO_LOITER, 20.0)
    assert -b.v.plant.measured().position_ned[2] == pytest.approx(3.0, abs=0.02)
    assert b.result(M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == M.MAV_RESULT_DENIED  # in the air
    assert b.c.landed_state() == M.MAV_LANDED_STATE_IN_AIR
    assert b.result(M.MAV_CMD_NAV_LAND, NAN, NAN, NAN, NAN, NAN, NAN, NAN) == M.MAV_RESULT_ACCEPTED
    b.v.run(1.5)
    assert b.c.landed_state() == M.MAV_LANDED_STATE_LANDING
    assert b.v.run_until(lambda: not b.c.armed, 20.0)
    assert b.c.landed_state() == M.MAV_LANDED_STATE_ON_GROUND


INF = math.inf


def test_infinite_parameters_are_denied_not_flown() -> None:
    """Found by tests/test_fuzz.py: ±inf where a number is read is DENIED (NaN keeps its
    meaning where the spec gives it one), and the vehicle flies on with finite references."""
    b = Bench()
    b.result(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    b.later()
    for yaw in (INF, -INF):
        assert b.result(M.MAV_CMD_NAV_TAKEOFF, NAN, NAN, NAN, yaw, NAN, NAN, 3.0) == M.MAV_RESULT_DENIED
    assert b.c.mode != FlightMode.AUTO_TAKEOFF
    assert b.result(M.MAV_CMD_NAV_TAKEOFF, NAN, NAN, NAN, NAN, NAN, NAN, 3.0) == M.MAV_RESULT_ACCEPTED
    assert b.v.run_until(lambda: b.c.mode == FlightMode.AUTO_LOITER, 20.0)
    lat, lon, alt = b.v.ltp.ned_to_geodetic(np.array([1.0, 0.0, -3.0]))
    assert b.result(M.MAV_CMD_DO_REPOSITION, -1, 1, 0, INF, lat, lon, alt) == M.MAV_RESULT_DENIED
    assert b.result(M.MAV_CMD_NAV_LAND, NAN, NAN, NAN, -INF, NAN, NAN, NAN) == M.MAV_RESULT_DENIED
    assert b.c.mode == FlightMode.AUTO_LOITER
    assert b.result(M.MAV_CMD_MISSION_START, INF) == M.MAV_RESULT_DENIED
    assert b.result(M.MAV_CMD_DO_SET_MODE, 1, INF, 0) == M.MAV_RESULT_DENIED
    assert b.result(M.MAV_CMD_DO_SET_MODE, 1, 4, -INF) == M.MAV_RESULT_DENIED
    assert b.long(M.MAV_CMD_GET_MESSAGE_INTERVAL, 1e38)[0].result == M.MAV_RESULT_DENIED  # no MESSAGE_INTERVAL
    assert len(b.long(M.MAV_CMD_GET_MESSAGE_INTERVAL, 1e38)) == 1
    b.v.run(1.0)
    assert np.all(np.isfinite(np.array(b.v.log_ref)))
    assert -b.v.plant.measured().position_ned[2] == pytest.approx(3.0, abs=0.02)


def test_do_set_mode_set_mode_message_rtl_and_reposition() -> None:
    b = Bench()
    b.v.upload(circle_mission())
    b.result(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    b.c.takeoff(2.0)
    b.v.run_until(lambda: b.c.mode == FlightMode.AUTO_LOITER, 20.0)
    # MAVSDK's start_mission: DO_SET_MODE p1 = 1 | 128, p2 = 4, p3 = 4
    assert b.result(M.MAV_CMD_DO_SET_MODE, 129, 4, 4) == M.MAV_RESULT_ACCEPTED
    assert b.c.mode == FlightMode.AUTO_MISSION and b.c.flying_mission()
    # MAVSDK's pause (Hold), as a full custom_mode in p2
    assert b.result(M.MAV_CMD_DO_SET_MODE, 1, FlightMode.AUTO_LOITER.custom_mode, 0) == M.MAV_RESULT_ACCEPTED
    assert b.c.mode == FlightMode.AUTO_LOITER
    b.later()
    assert b.result(M.MAV_CMD_DO_SET_MODE, 1, 1, 0) == M.MAV_RESULT_DENIED  # MANUAL
    b.out.clear()
    b.handler.handle(M.MAVLink_set_mode_message(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                                FlightMode.POSCTL.custom_mode), GCS)  # QGroundControl
    assert b.out[0].get_type() == "COMMAND_ACK" and b.out[0].result == M.MAV_RESULT_ACCEPTED
    assert b.c.mode == FlightMode.POSCTL
    lat, lon, alt = b.v.ltp.ned_to_geodetic(np.array([2.0, 1.0, -3.0]))
    assert b.result(M.MAV_CMD_DO_REPOSITION, -1, 1, 0, NAN, lat, lon, alt) == M.MAV_RESULT_ACCEPTED
    b.v.run(8.0)
    np.testing.assert_allclose(b.v.plant.measured().position_ned, [2.0, 1.0, -3.0], atol=0.02)
    assert b.result(M.MAV_CMD_NAV_RETURN_TO_LAUNCH) == M.MAV_RESULT_ACCEPTED
    assert b.c.mode == FlightMode.AUTO_RTL
    assert b.v.run_until(lambda: not b.c.armed, 40.0)
    np.testing.assert_allclose(b.v.plant.measured().position_ned, [0.0, 0.0, 0.0], atol=0.02)


def test_request_message_get_home_and_intervals() -> None:
    b = Bench()
    out = b.long(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert [m.get_type() for m in out] == ["COMMAND_ACK", "AUTOPILOT_VERSION"]
    assert out[1].capabilities & M.MAV_PROTOCOL_CAPABILITY_MISSION_INT and out[1].capabilities == CAPABILITIES
    out = b.long(M.MAV_CMD_GET_HOME_POSITION)
    assert out[1].get_type() == "HOME_POSITION" and out[1].latitude == int(round(b.v.ltp.home.lat_deg * 1e7))
    out = b.long(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE)
    assert out[1].landed_state == M.MAV_LANDED_STATE_ON_GROUND
    sched = b.schedulers["ep0"]
    assert b.result(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, 20000) == M.MAV_RESULT_ACCEPTED
    assert sched.intervals[M.MAVLINK_MSG_ID_ATTITUDE] == pytest.approx(0.02)
    b.later()
    assert b.result(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, -1) == M.MAV_RESULT_ACCEPTED
    assert sched.intervals[M.MAVLINK_MSG_ID_ATTITUDE] is None
    out = b.long(M.MAV_CMD_GET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE)
    assert out[1].interval_us == -1
    b.later()
    assert b.result(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, 0) == M.MAV_RESULT_ACCEPTED
    assert sched.intervals[M.MAVLINK_MSG_ID_ATTITUDE] == pytest.approx(0.1)
    assert b.result(M.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 1000) == M.MAV_RESULT_DENIED


def test_scheduler_fires_control_streams_on_the_same_tick() -> None:
    s = StreamScheduler(control_intervals(50.0))
    fired = {}
    for k in range(1000):
        for mid in s.due(k * 0.002):
            fired.setdefault(mid, []).append(k)
    att = fired[M.MAVLINK_MSG_ID_ATTITUDE]
    assert len(att) == 100 and att == fired[M.MAVLINK_MSG_ID_LOCAL_POSITION_NED] \
        == fired[M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED] == fired[M.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS]
    assert len(fired[M.MAVLINK_MSG_ID_SYS_STATUS]) == 2


def test_sys_status_bits_are_truthful() -> None:
    b = Bench()
    st = b.telemetry.sys_status()
    sensors = M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL | M.MAV_SYS_STATUS_SENSOR_3D_MAG \
        | M.MAV_SYS_STATUS_SENSOR_GPS
    assert st.onboard_control_sensors_present & sensors == sensors
    assert st.onboard_control_sensors_health & sensors == sensors
    assert st.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK
    fence = M.MAV_SYS_STATUS_GEOFENCE  # no fence: not present, not enabled, not breached
    assert not st.onboard_control_sensors_present & fence and not st.onboard_control_sensors_enabled & fence
    assert st.onboard_control_sensors_health & fence
    b.v.clock.advance(1.0)  # no fresh state: unhealthy, not armable
    st = b.telemetry.sys_status()
    assert st.onboard_control_sensors_health & sensors == 0
    assert not st.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK


def test_gcs_heartbeat_loss_holds_then_lands() -> None:
    b = Bench()
    c = b.c
    c.gcs_heartbeat(b.v.clock())
    c.arm()
    c.takeoff(2.0)
    b.v.speedup = 1.0  # wall time as fast as simulated time
    for _ in range(2000):  # 4 s: heartbeats keep coming
        b.v.tick()
        c.gcs_heartbeat(b.v.clock())
    assert c.mode == FlightMode.AUTO_LOITER and c.failsafe is None
    b.v.run(c.settings.gcs_timeout_s + 0.1)
    assert c.failsafe == "gcs_hold" and c.mode == FlightMode.AUTO_LOITER
    b.v.run(c.settings.gcs_hold_s + 0.1)
    assert c.failsafe == "gcs_land" and c.mode == FlightMode.AUTO_LAND
    assert b.v.run_until(lambda: not c.armed, 20.0)
    texts = b.v.texts()
    assert "Failsafe: GCS link lost, holding" in texts and "Failsafe: GCS still lost, landing" in texts


def test_no_failsafe_without_a_gcs_or_on_the_ground() -> None:
    b = Bench()
    b.c.arm()
    b.c.takeoff(1.0)
    b.v.speedup = 1.0
    b.v.run(b.c.settings.gcs_timeout_s + 2.0)  # no GCS heartbeat ever: nothing to lose
    assert b.c.failsafe is None and b.c.mode == FlightMode.AUTO_LOITER


def test_offboard_setpoints_and_their_timeout() -> None:
    b = Bench()
    c = b.c
    c.arm()
    assert b.result(M.MAV_CMD_DO_SET_MODE, 1, 6, 0) == M.MAV_RESULT_ACCEPTED
    b.v.run(1.0)
    assert c.detector.landed  # offboard without a setpoint: stays on the ground
    b.v.speedup = 1.0
    mask_pos_yaw = 8 | 16 | 32 | 64 | 128 | 256 | 2048
    for _ in range(int(8.0 / b.v.dt)):
        c.offboard_setpoint(M.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, M.MAV_FRAME_LOCAL_NED, mask_pos_yaw, 1.0, -1.0, -2.0, 0, 0, 0, 0, 0, 0, 0.5, 0), b.v.clock())
        b.v.tick()
    np.testing.assert_allclose(b.v.plant.measured().position_ned, [1.0, -1.0, -2.0], atol=0.02)
    assert b.v.plant.measured().euler[2] == pytest.approx(0.5, abs=0.01)
    # velocity setpoints integrate the position
    vel_only = 1 | 2 | 4 | 64 | 128 | 256 | 1024 | 2048
    for _ in range(int(2.0 / b.v.dt)):
        c.offboard_setpoint(M.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, M.MAV_FRAME_LOCAL_NED, vel_only, 0, 0, 0, 0.5, 0, 0, 0, 0, 0, 0, 0), b.v.clock())
        b.v.tick()
    assert c.last.reference[0] == pytest.approx(2.0, abs=0.01) and c.last.reference[3] == 0.5
    c.offboard_setpoint(M.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, M.MAV_FRAME_BODY_NED, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0), b.v.clock())
    assert any("frame" in m.text for m in c.outbox if m.get_type() == "STATUSTEXT")
    b.v.run(c.settings.offboard_timeout_s + 0.1)  # the stream stops
    assert c.mode == FlightMode.AUTO_LOITER
    assert "Failsafe: offboard setpoints lost, holding" in b.v.texts()


# --- found by a spec review (each failed before its fix) ------------------------------

def test_a_command_repeated_after_another_one_is_acted_on_not_taken_for_a_resend() -> None:
    """MAVSDK hold(), return_to_launch(), hold() within a second: the second hold is flown."""
    b = Bench()
    b.result(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    b.later()
    b.result(M.MAV_CMD_NAV_TAKEOFF, NAN, NAN, NAN, NAN, NAN, NAN, 3.0)
    b.v.run_until(lambda: b.c.mode == FlightMode.AUTO_LOITER, 20.0)
    hold = (1 | 128, 4, 3)
    b.later()
    assert b.result(M.MAV_CMD_DO_SET_MODE, *hold) == M.MAV_RESULT_ACCEPTED
    b.v.clock.advance(0.5)
    assert b.result(M.MAV_CMD_NAV_RETURN_TO_LAUNCH) == M.MAV_RESULT_ACCEPTED and b.c.mode == FlightMode.AUTO_RTL
    b.v.clock.advance(0.5)
    assert b.result(M.MAV_CMD_DO_SET_MODE, *hold) == M.MAV_RESULT_ACCEPTED
    assert b.c.mode == FlightMode.AUTO_LOITER
    assert b.result(M.MAV_CMD_DO_SET_MODE, *hold) == M.MAV_RESULT_ACCEPTED  # a resend of it: cached, harmless


def test_command_int_takeoff_in_the_amsl_frame_subtracts_home() -> None:
    b = Bench()
    b.result(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    b.later()
    home = b.v.ltp.home.alt_m
    b.out.clear()
    b.handler.handle(M.MAVLink_command_int_message(1, 1, M.MAV_FRAME_GLOBAL, M.MAV_CMD_NAV_TAKEOFF, 0, 0,
                                                   NAN, NAN, NAN, NAN, 0, 0, home + 4.0), GCS)
    assert b.out[0].result == M.MAV_RESULT_ACCEPTED
    assert b.v.run_until(lambda: b.c.mode == FlightMode.AUTO_LOITER, 20.0)
    assert -b.v.plant.measured().position_ned[2] == pytest.approx(4.0, abs=0.02)  # 4 m above home, not 4 + home


def test_takeoff_in_the_air_never_descends() -> None:
    b = Bench()
    b.result(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    b.later()
    b.result(M.MAV_CMD_NAV_TAKEOFF, NAN, NAN, NAN, NAN, NAN, NAN, 6.0)
    assert b.v.run_until(lambda: b.c.mode == FlightMode.AUTO_LOITER, 30.0)
    b.later()
    assert b.result(M.MAV_CMD_NAV_TAKEOFF, NAN, NAN, NAN, NAN, NAN, NAN, NAN) == M.MAV_RESULT_ACCEPTED  # MIS_TKO_ALT
    b.v.run(5.0)
    assert -b.v.plant.measured().position_ned[2] == pytest.approx(6.0, abs=0.02)


def test_message_intervals_beyond_int32_are_denied_and_get_never_overflows() -> None:
    b = Bench()
    assert b.result(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, 3.6e9) == M.MAV_RESULT_DENIED
    b.schedulers["ep0"].set_interval(M.MAVLINK_MSG_ID_ATTITUDE, 1e4)  # a tiny SRn_HZ gives this too
    out = b.long(M.MAV_CMD_GET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE)
    assert out[1].interval_us == 2**31 - 1
    out[1].pack(M.MAVLink(None, 1, 1))  # it fits the wire


def test_set_current_reports_the_new_item_and_minus_one_means_the_current_one() -> None:
    b = Bench()
    b.v.upload(circle_mission())
    b.result(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    b.result(M.MAV_CMD_MISSION_START, 0, 0)
    b.v.run(1.0)
    b.c.outbox.clear()
    assert b.result(M.MAV_CMD_DO_SET_MISSION_CURRENT, 1) == M.MAV_RESULT_ACCEPTED
    current = [m for m in b.c.outbox if m.get_type() == "MISSION_CURRENT"]
    assert current and current[-1].seq == 1 and b.c.executor.seq == 1
    b.later()
    assert b.result(M.MAV_CMD_DO_SET_MISSION_CURRENT, -1) == M.MAV_RESULT_ACCEPTED
    assert b.c.store.current == 1


def test_mission_current_total_without_a_mission_is_uint16_max() -> None:
    b = Bench()
    assert b.c.mission_current().total == 0xFFFF
    b.v.upload(circle_mission())
    assert b.c.mission_current().total == len(circle_mission())


def test_only_a_ground_station_heartbeat_feeds_the_gcs_link_failsafe() -> None:
    """PX4 counts only MAV_TYPE_GCS heartbeats: another vehicle's or a companion's must not keep
    the link-loss failsafe from firing."""
    b = Bench()
    link = GcsLink(b.c, [EndpointConfig("127.0.0.1", 0, "127.0.0.1", 9, 10.0)], clock=b.v.clock)
    try:
        assert b.c.gcs_watchdog.last is None
        link.dispatch(M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, 0, 0, 4, 3),
                      Peer("ep0", 2, 1), b.v.clock())
        link.dispatch(M.MAVLink_heartbeat_message(M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3),
                      Peer("ep0", 3, 191), b.v.clock())
        assert b.c.gcs_watchdog.last is None
        link.dispatch(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3),
                      GCS, b.v.clock())
        assert b.c.gcs_watchdog.last == b.v.clock()
    finally:
        link.close()


def test_land_while_armed_on_the_ground_disarms_as_after_a_landing() -> None:
    """It stayed armed in AUTO.LAND for good (the descent never began on the ground)."""
    b = Bench()
    b.result(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    b.later()
    assert b.result(M.MAV_CMD_NAV_LAND, NAN, NAN, NAN, NAN, NAN, NAN, NAN) == M.MAV_RESULT_ACCEPTED
    assert b.v.run_until(lambda: not b.c.armed, b.c.settings.disarm_after_land_s + 1.0)


def test_change_speed_lasts_until_the_mode_changes_and_minus_two_restores_the_parameter() -> None:
    """MAV_CMD_DO_CHANGE_SPEED: "The value persists until it is overridden or there is a mode
    change"; −2 "return to default vehicle speed". It used to overwrite MIS_SPEED for good."""
    b = Bench()
    fly = lambda: b.c.context(b.v.plant.measured()).settings  # noqa: E731 - the settings as flown
    assert b.result(M.MAV_CMD_DO_CHANGE_SPEED, 1, 3.0, -1) == M.MAV_RESULT_ACCEPTED
    assert b.result(M.MAV_CMD_DO_CHANGE_SPEED, 2, 0.5, -1) == M.MAV_RESULT_ACCEPTED
    assert (fly().cruise_speed, fly().climb_speed) == (3.0, 0.5) and b.c.settings.cruise_speed == 1.0
    assert b.result(M.MAV_CMD_DO_CHANGE_SPEED, 1, -2.0, -1) == M.MAV_RESULT_ACCEPTED
    assert (fly().cruise_speed, fly().climb_speed) == (1.0, 0.5)
    b.c.set_mode(FlightMode.POSCTL)
    assert fly().climb_speed == 1.0  # a mode change ends it
    assert b.result(M.MAV_CMD_DO_CHANGE_SPEED, 1, 99.0, -1) == M.MAV_RESULT_DENIED


# --- commands take only the values the spec gives them (issue 8, item 10) -------------

GARBAGE_P1 = (NAN, INF, -INF, 1e30, -1e30, 3.4e38, 0.5, 2.0, -1.0, 0.999999, 1.000001)


@pytest.mark.parametrize("p1", GARBAGE_P1)
def test_arm_disarm_arms_only_on_exactly_one_and_disarms_only_on_exactly_zero(p1: float) -> None:
    """An independent fuzz run left the vehicle armed: `p1 >= 0.5` armed on +inf, 1e30, 3.4e38.
    ArduPilot compares with 1.0 and 0.0; anything else is DENIED and changes nothing."""
    b = Bench()
    assert b.result(M.MAV_CMD_COMPONENT_ARM_DISARM, p1) == M.MAV_RESULT_DENIED
    assert b.result(M.MAV_CMD_COMPONENT_ARM_DISARM, p1, 21196) == M.MAV_RESULT_DENIED  # forced neither
    assert not b.c.armed
    assert any(m.text.startswith("COMPONENT_ARM_DISARM denied: param1") for m in b.c.outbox
               if m.get_type() == "STATUSTEXT")
    b.later()
    assert b.result(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) == M.MAV_RESULT_ACCEPTED and b.c.armed
    b.later()
    assert b.result(M.MAV_CMD_COMPONENT_ARM_DISARM, p1) == M.MAV_RESULT_DENIED
    assert b.c.armed  # no disarm by garbage either
    b.later()
    assert b.result(M.MAV_CMD_COMPONENT_ARM_DISARM, 0.0) == M.MAV_RESULT_ACCEPTED and not b.c.armed


def test_force_is_exactly_21196_and_other_param2_values_are_denied() -> None:
    b = Bench()
    b.c.mode = FlightMode.AUTO_MISSION  # no mission: only a forced arm passes
    for p2 in (21196.5, 21195.0, INF, 1e30, 7.0):
        b.later()
        assert b.result(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, p2) == M.MAV_RESULT_DENIED
        assert not b.c.armed
    b.later()
    # NaN: unused, not forced: pre-arm refuses
    assert b.result(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, NAN) == M.MAV_RESULT_TEMPORARILY_REJECTED
    assert any("no mission" in m.text for m in b.c.outbox if m.get_type() == "STATUSTEXT")
    b.later()
    assert b.result(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 21196.0) == M.MAV_RESULT_ACCEPTED and b.c.armed


def test_fractions_where_an_integer_or_an_enum_is_meant_are_denied() -> None:
    """int(p1) used to make 0.5 item 0, message 0 (HEARTBEAT), mode 4/3."""
    b = Bench()
    b.v.upload(circle_mission())
    b.c.set_current_item(1)
    for command, params in ((M.MAV_CMD_DO_SET_MISSION_CURRENT, (0.5,)), (M.MAV_CMD_DO_SET_MODE, (1, 4.5, 4)),
                            (M.MAV_CMD_DO_SET_MODE, (1, 4, 3.5)), (M.MAV_CMD_DO_CHANGE_SPEED, (0.5, 3.0)),
                            (M.MAV_CMD_REQUEST_MESSAGE, (M.MAVLINK_MSG_ID_HOME_POSITION + 0.5,)),
                            (M.MAV_CMD_SET_MESSAGE_INTERVAL, (M.MAVLINK_MSG_ID_ATTITUDE + 0.5, 20000)),
                            (M.MAV_CMD_MISSION_START, (0.5,)), (M.MAV_CMD_NAV_RETURN_TO_LAUNCH, (0.5,)),
                            (M.MAV_CMD_SET_MESSAGE_INTERVAL, (M.MAVLINK_MSG_ID_ATTITUDE, -5.0))):
        b.later()
        assert b.result(command, *params) == M.MAV_RESULT_DENIED, (command, params)
    assert b.c.store.current == 1 and b.c.mode == FlightMode.AUTO_LOITER
    assert b.c.speeds.cruise_speed is None and b.c.speeds.climb_speed is None
    assert b.schedulers["ep0"].intervals[M.MAVLINK_MSG_ID_ATTITUDE] == pytest.approx(0.1)


def test_nan_keeps_its_meaning_where_the_spec_gives_it_one() -> None:
    """MAVSDK's NaN for unused params and "keep" still works: land here, takeoff to MIS_TKO_ALT."""
    b = Bench()
    assert b.result(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, NAN, NAN, NAN, NAN, NAN, NAN) == M.MAV_RESULT_ACCEPTED
    b.later()
    assert b.result(M.MAV_CMD_NAV_TAKEOFF, NAN, NAN, NAN, NAN, NAN, NAN, NAN) == M.MAV_RESULT_ACCEPTED
    assert b.c.mode == FlightMode.AUTO_TAKEOFF
    b.later()
    assert b.result(M.MAV_CMD_DO_CHANGE_SPEED, NAN, 2.0, NAN) == M.MAV_RESULT_ACCEPTED  # NaN kind: cruise
    assert b.c.speeds.cruise_speed == 2.0
    b.later()
    assert b.result(M.MAV_CMD_NAV_LAND, NAN, NAN, NAN, NAN, NAN, NAN, NAN) == M.MAV_RESULT_ACCEPTED
    assert b.c.mode == FlightMode.AUTO_LAND


def test_positions_beyond_the_globe_or_half_unset_are_denied() -> None:
    """LAND at (NaN, 8.5) flew a NaN target; latitude 1e30 likewise."""
    b = Bench()
    b.result(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    b.later()
    b.result(M.MAV_CMD_NAV_TAKEOFF, NAN, NAN, NAN, NAN, NAN, NAN, 2.0)
    assert b.v.run_until(lambda: b.c.mode == FlightMode.AUTO_LOITER, 20.0)
    for lat, lon in ((NAN, 8.5), (47.0, NAN), (1e30, 8.5), (91.0, 8.5), (47.0, 181.0)):
        b.later()
        assert b.result(M.MAV_CMD_NAV_LAND, NAN, NAN, NAN, NAN, lat, lon, NAN) == M.MAV_RESULT_DENIED, (lat, lon)
        assert b.result(M.MAV_CMD_DO_REPOSITION, -1, 1, 0, NAN, lat, lon, 490.0) == M.MAV_RESULT_DENIED
    assert b.result(M.MAV_CMD_NAV_TAKEOFF, NAN, NAN, NAN, 1e30, NAN, NAN, 3.0) == M.MAV_RESULT_DENIED  # yaw
    assert b.c.mode == FlightMode.AUTO_LOITER
    b.v.run(0.5)
    assert np.all(np.isfinite(np.array(b.v.log_ref)))


# --- COM_DISARM_PRFLT and feasibility before a flight from the ground (issue 8, item 4) ---

def test_armed_on_the_ground_without_a_takeoff_disarms_after_com_disarm_prflt() -> None:
    """PX4's pre-flight auto-disarm (10 s): a vehicle armed and left on the ground disarms itself."""
    b = Bench()
    b.v.speedup = 1.0  # wall time as fast as flight time
    assert b.c.settings.disarm_preflight_s == 10.0
    b.c.arm()
    b.v.run(9.5)
    assert b.c.armed
    b.v.run(1.0)
    assert not b.c.armed
    assert "Disarmed (no takeoff in 10 s)" in b.v.texts()


def test_the_preflight_timeout_needs_both_flight_and_wall_time() -> None:
    """Lockstep at 20x: 10 s of flight time are half a second of a script's arm-then-start; a
    stalled simulator: wall seconds without flight time. Neither alone disarms."""
    b = Bench()
    b.c.arm()
    b.v.run(12.0)  # speedup 20: 0.6 s of wall time
    assert b.c.armed
    b.v.clock.advance(10.0)
    b.v.run(0.01)
    assert not b.c.armed


def test_preflight_disarm_off_when_negative_and_never_after_a_takeoff() -> None:
    b = Bench()
    b.v.speedup = 1.0
    b.c.settings.disarm_preflight_s = -1.0
    b.c.arm()
    b.v.run(12.0)
    assert b.c.armed
    b.c.settings.disarm_preflight_s = 10.0
    b.c.takeoff(1.0)
    assert b.v.run_until(lambda: not b.c.detector.landed, 10.0)
    b.v.run(12.0)  # hovering: in the air, not pre-flight
    assert b.c.armed


def test_a_stored_mission_that_would_not_take_off_is_not_started_from_the_ground() -> None:
    """Uploaded in the air (no takeoff check then), flown from the ground: MISSION_START, DO_SET_MODE
    and arming in AUTO.MISSION refuse it with the reason instead of sitting armed on the ground."""
    from autopilot.vehicle.mission import MissionItem
    b = Bench()
    b.v.upload([MissionItem(0, M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_CMD_NAV_WAYPOINT, z=0.0),
                MissionItem(1, M.MAV_FRAME_MISSION, M.MAV_CMD_NAV_LAND, param4=NAN, x=NAN, y=NAN, z=NAN)])
    b.c.arm()
    assert b.result(M.MAV_CMD_MISSION_START, 0) == M.MAV_RESULT_DENIED
    assert "Mission rejected: item 0 at 0.00 m, no takeoff" in [m.text for m in b.c.outbox
                                                              if m.get_type() == "STATUSTEXT"]
    b.later()
    assert b.result(M.MAV_CMD_DO_SET_MODE, 129, 4, 4) == M.MAV_RESULT_DENIED
    assert b.c.mode == FlightMode.AUTO_LOITER and b.c.executor is None
    b.c.disarm()
    b.c.set_mode(FlightMode.AUTO_MISSION)
    assert b.c.prearm_failures() == ["mission invalid"]
    b.v.upload(circle_mission())
    assert b.c.prearm_failures() == []


def test_the_ack_history_is_bounded_and_counts_every_ack() -> None:
    """A long session answers millions of commands: the handler keeps only the latest ACKs."""
    from autopilot.gcs.commands import ACK_HISTORY

    b = Bench()
    for _ in range(ACK_HISTORY + 10):
        b.later()
        b.result(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    h = b.handler
    assert len(h.acks) == ACK_HISTORY and h.ack_count == ACK_HISTORY + 10
    assert h.acks_since(h.ack_count - 2) == [(M.MAV_CMD_REQUEST_MESSAGE, M.MAV_RESULT_ACCEPTED)] * 2
    assert h.acks_since(h.ack_count) == []
