"""The body(FRD) → NED rotation of a unit quaternion [w, x, y, z] and its ZYX Euler angles,
written once for every side.

R(q) is the paper's R_t (eq. 11; docs/DESIGN.md "Frames and state"). `rotation_elements`
is the one definition: the plant's kernels compile it (`rotation_matrix`), and Python
callers (the link's encoder and decoder, the sensor models) run the same source
interpreted (`body_to_ned`, `ned_to_body`, `rotation_array`): a call into compiled code
would cost more than the nine products, and would compile at its first use, in the middle
of a flight's first exchange. Both give the same bits (tests/test_frames.py).
"""
from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from octo_core.jit import kernel


@kernel
def rotation_elements(w: float, x: float, y: float, z: float) -> tuple[float, ...]:
    """R(q) row by row (r00, r01, r02, r10, ..., r22) for a unit quaternion [w, x, y, z]."""
    return (1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y))


# The same function, interpreted (NUMBA_DISABLE_JIT=1 leaves the plain function, without py_func).
_elements = getattr(rotation_elements, "py_func", rotation_elements)


@kernel
def rotation_matrix(q: np.ndarray) -> np.ndarray:
    """R(q) as a 3×3 array for a unit quaternion [w, x, y, z] (a kernel, callable from kernels)."""
    e = rotation_elements(q[0], q[1], q[2], q[3])
    r = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            r[i, j] = e[3 * i + j]
    return r


def rotation_array(q: Sequence[float]) -> np.ndarray:
    """R(q) as a 3×3 array for a unit quaternion [w, x, y, z], from Python (interpreted)."""
    return np.array(_elements(*q)).reshape(3, 3)


def body_to_ned(q: Sequence[float], v: Sequence[float]) -> tuple[float, float, float]:
    """Rotate a body FRD vector into NED: R(q) v for a unit quaternion [w, x, y, z]."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = _elements(*q)
    vx, vy, vz = v
    return (r00 * vx + r01 * vy + r02 * vz,
            r10 * vx + r11 * vy + r12 * vz,
            r20 * vx + r21 * vy + r22 * vz)


def ned_to_body(q: Sequence[float], v: Sequence[float]) -> tuple[float, float, float]:
    """Rotate an NED vector into body FRD: R(q)ᵀ v for a unit quaternion [w, x, y, z]."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = _elements(*q)
    vx, vy, vz = v
    return (r00 * vx + r10 * vy + r20 * vz,
            r01 * vx + r11 * vy + r21 * vz,
            r02 * vx + r12 * vy + r22 * vz)


@kernel
def euler_elements(w: float, x: float, y: float, z: float) -> tuple[float, float, float]:
    """ZYX Euler angles (roll φ, pitch θ, yaw ψ) of a unit quaternion [w, x, y, z] (eq. 11's angles).

    Pitch is clipped to ±90° where rounding puts the sine just outside [-1, 1]. The
    controller's and the plant's kernels compile it; `octo_core.state` runs it interpreted."""
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


euler_of = getattr(euler_elements, "py_func", euler_elements)  # interpreted, for Python callers
