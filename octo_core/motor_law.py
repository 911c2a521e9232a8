"""The command law: normalised motor command u in [0, 1] → commanded rotor speed (docs/DESIGN.md §10.4).

One compiled function for the plant's motors (sitl.dynamics) and the autopilot's model of
them (autopilot.vehicle.rotor_health), so that both read a command the same way:

- linear_speed: ω = ω_min + u (ω_max − ω_min) (Gazebo motor model, RotorPy);
- linear_thrust: k ω² = T_min + u (T_max − T_min), i.e. ω² = ω_min² + u (ω_max² − ω_min²)
  (PX4 SIH, jMAVSim).

A non-finite u gives 0.
"""
from __future__ import annotations

import math

import numpy as np

from octo_core.jit import kernel

LAW_LINEAR_SPEED, LAW_LINEAR_THRUST = 0.0, 1.0


@kernel
def command_speeds(u: np.ndarray, law: float, wmin: float, wmax: float, out: np.ndarray) -> None:
    """out[i] = the commanded speed of u[i] (clipped to [0, 1]) under the law (module docstring)."""
    for i in range(u.shape[0]):
        ui = u[i]
        if not math.isfinite(ui):
            ui = 0.0
        ui = min(max(ui, 0.0), 1.0)
        if law == LAW_LINEAR_THRUST:
            out[i] = math.sqrt(wmin * wmin + ui * (wmax * wmax - wmin * wmin))
        else:
            out[i] = wmin + ui * (wmax - wmin)
