"""The flight time series: one row per control step, written as CSV with a header.

The first columns are fixed (the flight-core contract); more columns may follow.
SI units, NED, radians; T* are commanded rotor thrusts (N), w* actual rotor speeds (rad/s).
"""
from __future__ import annotations

TIMESERIES_COLUMNS: tuple[str, ...] = (
    "t", "x", "y", "z", "vx", "vy", "vz", "roll", "pitch", "yaw", "p", "q", "r",
    "x_ref", "y_ref", "z_ref", "yaw_ref",
    *(f"T{i}" for i in range(1, 9)),
    *(f"w{i}" for i in range(1, 9)),
)

# Extra columns the in-process runner appends after TIMESERIES_COLUMNS.
EXTRA_COLUMNS: tuple[str, ...] = (
    "roll_ref", "pitch_ref",
    *(f"u{i}" for i in range(1, 9)),
    "s_x", "s_y", "s_roll", "s_pitch", "s_z", "s_yaw",
    "gamma_x", "gamma_y", "gamma_roll", "gamma_pitch", "gamma_z", "gamma_yaw",
    "T_cmd", "tau_roll", "tau_pitch", "tau_yaw",
    "landed", "status",
)
