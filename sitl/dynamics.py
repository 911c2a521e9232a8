"""Rigid-body dynamics of the coaxial octorotor (paper eq. 1-12 with the corrections of docs/DESIGN.md §3).

Pure kernels over float64 arrays (no I/O), compiled with numba. State layout
(`STATE_*` indices below): position NED, velocity NED, attitude quaternion body→NED
[w, x, y, z], body rates FRD, then one rotor speed per rotor. Attitude is integrated as
a quaternion so that the plant stays valid at any attitude a third-party autopilot may
reach; eq. (1)-(2) (the Euler-rate map) are used by the controller, and the physics is
the same rigid body:

    m ξ̈ = m g e3 − T R e3 − K_t ξ̇                      (eq. 10, docs/DESIGN.md §3.1)
    J ϑ̇ = Γ − ϑ × Jϑ − K_r ϑ  (+ rotor terms, realistic)  (eq. 3, 5, docs/DESIGN.md §3.2, §3.7)
    T_i = c_i k ω_i²,  Q_i = b ω_i²,  Γ from the rotor geometry (eq. 6, docs/DESIGN.md §3.3)
    ω̇_i = (ω_cmd,i − ω_i) / τ_m  (first-order motor; τ_m = 0: ω follows the command)

`c_i` is 1 for every rotor in the ideal profile and the coaxial loss factor for lower
rotors in the realistic one.
"""
from __future__ import annotations

import math

import numpy as np

from octo_core.frames import euler_elements, rotation_matrix
from octo_core.jit import kernel

STATE_POS = 0
STATE_VEL = 3
STATE_QUAT = 6
STATE_RATES = 10
STATE_ROTORS = 13
N_RIGID = 13

# Indices into the packed parameter vector built by `pack_parameters`.
P_MASS, P_JXX, P_JYY, P_JZZ, P_KT, P_KR, P_G, P_K, P_B, P_WMIN, P_WMAX, P_TAU, P_JROT, P_LAW = range(14)
N_PARAMS = 14
# Motor command laws (airframe `command_law`): rotor speed or rotor thrust linear in u.
LAW_LINEAR_SPEED, LAW_LINEAR_THRUST = 0.0, 1.0
# Columns of the per-rotor geometry array: x, y (body FRD, m), spin sign, thrust factor.
G_X, G_Y, G_SPIN, G_FACTOR = range(4)


def pack_parameters(mass: float, inertia: tuple[float, float, float], kt: float, kr: float,
                    g: float, k: float, b: float, omega_min: float, omega_max: float,
                    motor_tau: float, rotor_inertia: float, linear_thrust_law: bool = False) -> np.ndarray:
    """Packed physical parameters for the kernels (indices P_*)."""
    return np.array([mass, inertia[0], inertia[1], inertia[2], kt, kr, g, k, b,
                     omega_min, omega_max, motor_tau, rotor_inertia,
                     LAW_LINEAR_THRUST if linear_thrust_law else LAW_LINEAR_SPEED], dtype=np.float64)


@kernel
def speed_command(u: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Rotor-speed commands for normalised motor commands u (clipped to [0, 1]) under the command law.

    linear_speed: ω = ω_min + u (ω_max − ω_min) (Gazebo motor model, RotorPy);
    linear_thrust: k ω² = T_min + u (T_max − T_min) (PX4 SIH, jMAVSim). A non-finite u gives 0.
    """
    out = np.empty(u.shape[0])
    wmin, wmax = p[P_WMIN], p[P_WMAX]
    for i in range(u.shape[0]):
        ui = u[i]
        if not math.isfinite(ui):
            ui = 0.0
        ui = min(max(ui, 0.0), 1.0)
        if p[P_LAW] == LAW_LINEAR_THRUST:
            out[i] = math.sqrt(wmin * wmin + ui * (wmax * wmax - wmin * wmin))
        else:
            out[i] = wmin + ui * (wmax - wmin)
    return out


@kernel
def rotor_wrench(omega: np.ndarray, p: np.ndarray, geom: np.ndarray) -> np.ndarray:
    """[T, τφ, τθ, τψ] from rotor speeds: T_i = c_i k ω_i², torques r_i × (−T_i e3) and spin_i b ω_i² (eq. 6)."""
    out = np.zeros(4)
    for i in range(omega.shape[0]):
        w2 = omega[i] * omega[i]
        ti = geom[i, G_FACTOR] * p[P_K] * w2
        out[0] += ti
        out[1] -= geom[i, G_Y] * ti
        out[2] += geom[i, G_X] * ti
        out[3] += geom[i, G_SPIN] * p[P_B] * w2
    return out


@kernel
def derivative(x: np.ndarray, omega_cmd: np.ndarray, p: np.ndarray, geom: np.ndarray) -> np.ndarray:
    """Time derivative of the full state for held rotor-speed commands (eq. 3, 5, 6, 10)."""
    n = omega_cmd.shape[0]
    dx = np.zeros(x.shape[0])
    q = x[STATE_QUAT:STATE_QUAT + 4]
    pr, qr, rr = x[STATE_RATES], x[STATE_RATES + 1], x[STATE_RATES + 2]
    omega = x[STATE_ROTORS:STATE_ROTORS + n]

    # Motors: first order, or following the command exactly (τ_m = 0, ideal profile).
    tau_m = p[P_TAU]
    domega = np.zeros(n)
    if tau_m > 0.0:
        for i in range(n):
            domega[i] = (omega_cmd[i] - omega[i]) / tau_m
            dx[STATE_ROTORS + i] = domega[i]

    wr = rotor_wrench(omega, p, geom)
    thrust = wr[0]

    # Translation, eq. (10) with world-frame drag (docs/DESIGN.md §3.1): m ξ̈ = m g e3 − T R e3 − K_t ξ̇.
    r = rotation_matrix(q)
    m = p[P_MASS]
    for j in range(3):
        dx[STATE_POS + j] = x[STATE_VEL + j]
        dx[STATE_VEL + j] = -thrust * r[j, 2] / m - p[P_KT] * x[STATE_VEL + j] / m
    dx[STATE_VEL + 2] += p[P_G]

    # Attitude kinematics: q̇ = ½ q ⊗ [0, ϑ].
    w, qx, qy, qz = q[0], q[1], q[2], q[3]
    dx[STATE_QUAT + 0] = 0.5 * (-qx * pr - qy * qr - qz * rr)
    dx[STATE_QUAT + 1] = 0.5 * (w * pr + qy * rr - qz * qr)
    dx[STATE_QUAT + 2] = 0.5 * (w * qr + qz * pr - qx * rr)
    dx[STATE_QUAT + 3] = 0.5 * (w * rr + qx * qr - qy * pr)

    # Rotation, eq. (3) and (5), friction opposing the rotation (docs/DESIGN.md §3.2): J ϑ̇ = Γ − ϑ × Jϑ − K_r ϑ.
    jx, jy, jz = p[P_JXX], p[P_JYY], p[P_JZZ]
    tx = wr[1] - (qr * jz * rr - rr * jy * qr) - p[P_KR] * pr
    ty = wr[2] - (rr * jx * pr - pr * jz * rr) - p[P_KR] * qr
    tz = wr[3] - (pr * jy * qr - qr * jx * pr) - p[P_KR] * rr
    # Rotor inertia (realistic): rotor i's angular momentum is −spin_i J_r ω_i e3; its
    # reaction torque is spin_i J_r ω̇_i e3 and its gyroscopic term −ϑ × (h e3).
    jr = p[P_JROT]
    if jr > 0.0:
        h = 0.0
        for i in range(n):
            h -= geom[i, G_SPIN] * jr * omega[i]
            tz += geom[i, G_SPIN] * jr * domega[i]
        tx -= qr * h
        ty += pr * h
    dx[STATE_RATES + 0] = tx / jx
    dx[STATE_RATES + 1] = ty / jy
    dx[STATE_RATES + 2] = tz / jz
    return dx


@kernel
def rk4_step(x: np.ndarray, omega_cmd: np.ndarray, p: np.ndarray, geom: np.ndarray, dt: float) -> np.ndarray:
    """One classical fourth-order Runge-Kutta step of `derivative`, quaternion renormalised."""
    k1 = derivative(x, omega_cmd, p, geom)
    k2 = derivative(x + 0.5 * dt * k1, omega_cmd, p, geom)
    k3 = derivative(x + 0.5 * dt * k2, omega_cmd, p, geom)
    k4 = derivative(x + dt * k3, omega_cmd, p, geom)
    xn = x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    qn = math.sqrt(xn[6] ** 2 + xn[7] ** 2 + xn[8] ** 2 + xn[9] ** 2)
    for j in range(4):
        xn[STATE_QUAT + j] /= qn
    return xn


@kernel
def _level_keep_yaw(x: np.ndarray) -> None:
    """Set roll and pitch to zero, keep yaw (a vehicle standing on its landing gear)."""
    yaw = euler_elements(x[6], x[7], x[8], x[9])[2]
    x[6] = math.cos(0.5 * yaw)
    x[7] = 0.0
    x[8] = 0.0
    x[9] = math.sin(0.5 * yaw)


@kernel
def advance(x: np.ndarray, omega_cmd: np.ndarray, p: np.ndarray, geom: np.ndarray,
            dt: float, n_steps: int, landed: bool) -> bool:
    """Advance the state in place by `n_steps` RK4 steps with a ground plane at z = 0.

    The ground: while landed the body is held (no penetration, no sliding, no tipping)
    and only the motors evolve; it lifts off when the thrust's upward component exceeds
    the weight. A body that reaches z > 0 touches down inelastically. Returns the new
    landed flag. Rotor-speed commands are clamped to [ω_min, ω_max] here.
    """
    n = omega_cmd.shape[0]
    cmd = np.empty(n)
    for i in range(n):
        cmd[i] = min(max(omega_cmd[i], p[P_WMIN]), p[P_WMAX])
    for _ in range(n_steps):
        if p[P_TAU] <= 0.0:
            for i in range(n):
                x[STATE_ROTORS + i] = cmd[i]
        if landed:
            wr = rotor_wrench(x[STATE_ROTORS:STATE_ROTORS + n], p, geom)
            r = rotation_matrix(x[STATE_QUAT:STATE_QUAT + 4])
            if wr[0] * r[2, 2] > p[P_MASS] * p[P_G]:
                landed = False
            else:
                xn = rk4_step(x, cmd, p, geom, dt)
                for i in range(n):
                    x[STATE_ROTORS + i] = xn[STATE_ROTORS + i]
                continue
        xn = rk4_step(x, cmd, p, geom, dt)
        x[:] = xn
        if x[STATE_POS + 2] > 0.0:
            x[STATE_POS + 2] = 0.0
            for j in range(3):
                x[STATE_VEL + j] = 0.0
                x[STATE_RATES + j] = 0.0
            _level_keep_yaw(x)
            landed = True
    return landed


@kernel
def specific_force_body(x: np.ndarray, p: np.ndarray, geom: np.ndarray, landed: bool) -> np.ndarray:
    """Accelerometer reading (FRD, m/s²): (−T e3 − K_t Rᵀ ξ̇)/m in flight, −g e3 rotated on the ground."""
    n = geom.shape[0]
    r = rotation_matrix(x[STATE_QUAT:STATE_QUAT + 4])
    out = np.zeros(3)
    if landed:
        for j in range(3):
            out[j] = -p[P_G] * r[2, j]
        return out
    wr = rotor_wrench(x[STATE_ROTORS:STATE_ROTORS + n], p, geom)
    m = p[P_MASS]
    for j in range(3):
        vb = r[0, j] * x[STATE_VEL] + r[1, j] * x[STATE_VEL + 1] + r[2, j] * x[STATE_VEL + 2]
        out[j] = -p[P_KT] * vb / m
    out[2] -= wr[0] / m
    return out
