"""Control allocation for the thrust unit (Step 5, docs/DESIGN.md §4.5-§4.6).

B (4×N, eq. 6) maps rotor thrusts to [T, τφ, τθ, τψ]. Inside the rotor limits the
min-norm split B⁺ w is used; on saturation the wrench is kept by moving in the null
space of B (alternating projections between the box of rotor limits and the affine
set B x = w). If no split inside the limits gives the full wrench, yaw is given up
first (only [T, τφ, τθ] are kept), then the result is clipped.
"""
from __future__ import annotations

import numpy as np

from octo_core.jit import kernel

POCS_ITERATIONS = 40


@kernel
def _violation(x: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    v = 0.0
    for i in range(x.shape[0]):
        v = max(v, lo[i] - x[i], x[i] - hi[i])
    return v


@kernel
def _project(x: np.ndarray, w: np.ndarray, rows: int, B: np.ndarray, Bp: np.ndarray,
             lo: np.ndarray, hi: np.ndarray) -> None:
    """Alternate: clip to the box, then move back onto {B[:rows] x = w[:rows]} along B⁺."""
    n = x.shape[0]
    for _ in range(POCS_ITERATIONS):
        for i in range(n):
            x[i] = min(max(x[i], lo[i]), hi[i])
        for r in range(rows):
            res = w[r]
            for i in range(n):
                res -= B[r, i] * x[i]
            for i in range(n):
                x[i] += Bp[i, r] * res


@kernel
def allocate(w: np.ndarray, B: np.ndarray, Bpinv: np.ndarray, B3pinv: np.ndarray,
             lo: np.ndarray, hi: np.ndarray, x: np.ndarray) -> bool:
    """Rotor thrusts x (written in place) for wrench w within [lo, hi]; True when limits bound it."""
    n = x.shape[0]
    for i in range(n):
        acc = 0.0
        for r in range(4):
            acc += Bpinv[i, r] * w[r]
        x[i] = acc
    tol = 1e-9 * (1.0 + hi.max())
    if _violation(x, lo, hi) <= tol:
        return False
    _project(x, w, 4, B, Bpinv, lo, hi)
    if _violation(x, lo, hi) > tol:
        _project(x, w, 3, B, B3pinv, lo, hi)  # give up yaw first
    for i in range(n):
        x[i] = min(max(x[i], lo[i]), hi[i])
    return True


def pseudo_inverses(B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """B⁺ and the pseudo-inverse of its first three rows (thrust, roll, pitch) as N×4 arrays."""
    Bp = np.linalg.pinv(B)
    B3p = np.zeros_like(Bp)
    B3p[:, :3] = np.linalg.pinv(B[:3])
    return np.ascontiguousarray(Bp), np.ascontiguousarray(B3p)
