"""Second-order command filter (command-filtered backstepping, docs/DESIGN.md §4.3).

Gives the roll/pitch references and their first two derivatives without differentiating
measured signals: ẍ_c = ω² (x_d − x_c) − 2ζω ẋ_c, integrated with the exact
zero-order-hold discretisation of the same linear system over one control period (stable
for any ω Δt).
"""
from __future__ import annotations

import math

import numpy as np

from octo_core.jit import kernel


@kernel
def filter_step(state: np.ndarray, i: int, target: float, wn: float, zeta: float, dt: float) -> float:
    """Advance (x_c, ẋ_c) = state[i], state[i+1] toward `target` by dt; return ẍ_c at the new point."""
    xc = state[i] - target
    vc = state[i + 1]
    # Exact ZOH solution of ë + 2ζω ė + ω² e = 0 for e = x_c − target (critically damped
    # when ζ = 1, under/over-damped otherwise).
    a = zeta * wn
    if abs(zeta - 1.0) < 1e-9:
        ex = math.exp(-wn * dt)
        x_new = (xc + (vc + wn * xc) * dt) * ex
        v_new = (vc - wn * (vc + wn * xc) * dt) * ex
    elif zeta < 1.0:
        wd = wn * math.sqrt(1.0 - zeta * zeta)
        ex = math.exp(-a * dt)
        c, s = math.cos(wd * dt), math.sin(wd * dt)
        x_new = ex * (xc * c + (vc + a * xc) / wd * s)
        v_new = ex * (vc * c - (wn * wn * xc + a * vc) / wd * s)
    else:
        r = wn * math.sqrt(zeta * zeta - 1.0)
        l1, l2 = -a + r, -a - r
        c1 = (vc - l2 * xc) / (l1 - l2)
        c2 = xc - c1
        e1, e2 = math.exp(l1 * dt), math.exp(l2 * dt)
        x_new = c1 * e1 + c2 * e2
        v_new = c1 * l1 * e1 + c2 * l2 * e2
    state[i] = x_new + target
    state[i + 1] = v_new
    return -wn * wn * x_new - 2.0 * zeta * wn * v_new


def reference_filter_state(n: int) -> np.ndarray:
    """Zeroed state for n filtered signals (value, rate pairs)."""
    return np.zeros(2 * n)
