"""HIL sensor models: what the vehicle's IMU, magnetometer, barometer and GPS would read.

Pure functions of the plant's truth (a VehicleState) plus noise. Noise is drawn only in the
"realistic" profile, from a numpy Generator seeded explicitly and kept apart from the
plant's own stream, so that turning sensors on or off never changes the flight.

Units are those of HIL_SENSOR (107) and HIL_GPS (113): m/s², rad/s, gauss, hPa, °C, deg, m.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from octo_core.frames import rotation_array
from octo_core.geodesy import LocalTangentPlane
from octo_core.state import VehicleState

# Earth's field near the default home (Zurich), NED, gauss: 0.21 north, 0.015 east, 0.43 down
# (WMM: ~48 µT, inclination ~64°).
MAG_FIELD_NED_GAUSS = np.array([0.21, 0.015, 0.43])

# ISA troposphere (ICAO Doc 7488)
ISA_P0_HPA = 1013.25
ISA_T0_K = 288.15
ISA_LAPSE_K_PER_M = 0.0065
ISA_EXPONENT = 5.255877  # g M / (R L)
KELVIN = 273.15

# Sensor update rates as PX4's simulators use them; the IMU updates every sensor step.
MAG_RATE_HZ = 100.0
BARO_RATE_HZ = 50.0
GPS_RATE_HZ = 10.0
# ESC telemetry (ESC_STATUS, two messages per update for eight rotors): the spec recommends
# ~10 Hz; 50 Hz resolves the motor transients of the realistic profile (tau = 20 ms) and
# keeps two of every 10 exchanges' messages off the lockstep hot path. SET_MESSAGE_INTERVAL
# can ask for every step.
ESC_RATE_HZ = 50.0
# A good open-sky fix (the satellite geometry, not the noise, sets the dilution of precision).
GPS_HDOP = 0.8
GPS_VDOP = 1.2
GPS_SATELLITES = 12


def isa_pressure_hpa(alt_amsl_m: float) -> float:
    """ISA static pressure (hPa) at an altitude AMSL (m)."""
    return ISA_P0_HPA * (1.0 - ISA_LAPSE_K_PER_M * alt_amsl_m / ISA_T0_K) ** ISA_EXPONENT


def isa_altitude_m(pressure_hpa: float) -> float:
    """Pressure altitude (m) of an ISA static pressure (hPa): the inverse of isa_pressure_hpa."""
    return ISA_T0_K / ISA_LAPSE_K_PER_M * (1.0 - (pressure_hpa / ISA_P0_HPA) ** (1.0 / ISA_EXPONENT))


def isa_temperature_c(alt_amsl_m: float) -> float:
    """ISA temperature (°C) at an altitude AMSL (m)."""
    return ISA_T0_K - ISA_LAPSE_K_PER_M * alt_amsl_m - KELVIN


@dataclass(frozen=True)
class SensorNoise:
    """Standard deviations of white noise added to each reading (0 = exact)."""

    accel_m_s2: float = 0.0
    gyro_rad_s: float = 0.0
    mag_gauss: float = 0.0
    baro_hpa: float = 0.0
    gps_horizontal_m: float = 0.0
    gps_vertical_m: float = 0.0
    gps_velocity_m_s: float = 0.0

    @classmethod
    def for_profile(cls, profile: str) -> SensorNoise:
        """No noise for "ideal"; consumer-grade figures (of PX4's Gazebo sensor plugins) otherwise."""
        if profile == "ideal":
            return cls()
        return REALISTIC_NOISE


REALISTIC_NOISE = SensorNoise(accel_m_s2=0.05, gyro_rad_s=0.005, mag_gauss=0.005, baro_hpa=0.01,
                              gps_horizontal_m=0.3, gps_vertical_m=0.5, gps_velocity_m_s=0.05)

# Stream key that separates the sensors' random numbers from the plant's (same seed).
SENSOR_STREAM = 0x5E5


@dataclass
class ImuReading:
    """One HIL_SENSOR worth of readings (body FRD)."""

    accel: np.ndarray  # specific force, m/s²
    gyro: np.ndarray  # rad/s
    mag: np.ndarray  # gauss
    abs_pressure_hpa: float
    pressure_alt_m: float
    temperature_c: float


@dataclass
class GpsReading:
    """One HIL_GPS worth of readings."""

    lat_deg: float
    lon_deg: float
    alt_m: float  # AMSL
    velocity_ned: np.ndarray  # m/s
    hdop: float
    vdop: float
    satellites: int


class SensorModel:
    """Readings from truth, with the profile's noise drawn from an explicitly seeded stream."""

    def __init__(self, ltp: LocalTangentPlane, profile: str = "ideal", seed: int = 0,
                 noise: SensorNoise | None = None,
                 mag_field_ned: np.ndarray = MAG_FIELD_NED_GAUSS) -> None:
        self.ltp = ltp
        self.noise = SensorNoise.for_profile(profile) if noise is None else noise
        self.rng = np.random.default_rng([seed, SENSOR_STREAM])
        self.mag_field_ned = np.asarray(mag_field_ned, dtype=float)

    def _gauss(self, std: float, size: int | None = None) -> np.ndarray | float:
        if std == 0.0:
            return np.zeros(size) if size else 0.0
        return self.rng.normal(0.0, std, size)

    def imu(self, truth: VehicleState) -> ImuReading:
        """Accelerometer, gyro, magnetometer and barometer readings."""
        n = self.noise
        q = np.asarray(truth.quaternion, dtype=float)
        r_bn = rotation_array(q / np.linalg.norm(q))
        alt = self.ltp.home.alt_m - float(truth.position_ned[2])
        pressure = isa_pressure_hpa(alt) + float(self._gauss(n.baro_hpa))
        return ImuReading(
            accel=np.asarray(truth.accel_body, dtype=float) + self._gauss(n.accel_m_s2, 3),
            gyro=np.asarray(truth.body_rates, dtype=float) + self._gauss(n.gyro_rad_s, 3),
            mag=r_bn.T @ self.mag_field_ned + self._gauss(n.mag_gauss, 3),
            abs_pressure_hpa=pressure,
            pressure_alt_m=isa_altitude_m(pressure),
            temperature_c=isa_temperature_c(alt),
        )

    def gps(self, truth: VehicleState) -> GpsReading:
        """GPS position (WGS-84) and NED velocity."""
        n = self.noise
        pos = np.asarray(truth.position_ned, dtype=float) + np.array([
            self._gauss(n.gps_horizontal_m), self._gauss(n.gps_horizontal_m), self._gauss(n.gps_vertical_m)])
        lat, lon, alt = self.ltp.ned_to_geodetic(pos)
        return GpsReading(
            lat_deg=lat, lon_deg=lon, alt_m=alt,
            velocity_ned=np.asarray(truth.velocity_ned, dtype=float) + self._gauss(n.gps_velocity_m_s, 3),
            hdop=GPS_HDOP, vdop=GPS_VDOP, satellites=GPS_SATELLITES,
        )


def course_over_ground_cdeg(velocity_ned: np.ndarray) -> int:
    """Course over ground in centidegrees 0..35999 (HIL_GPS `cog`); 65535 when nearly still."""
    vn, ve = float(velocity_ned[0]), float(velocity_ned[1])
    if math.hypot(vn, ve) < 0.05:
        return 65535
    return int(round(math.degrees(math.atan2(ve, vn)) % 360.0 * 100.0)) % 36000
