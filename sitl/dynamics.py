"""Rigid-body dynamics of the coaxial octorotor (paper eq. 1-12 with the corrections of docs/DESIGN.md §3).

Pure kernels over float64 arrays (no I/O), compiled with numba. State layout
(`STATE_*` indices below): position NED, velocity NED, attitude quaternion body→NED
[w, x, y, z], body rates FRD, then one rotor speed per rotor. Attitude is integrated as
a quaternion so that the plant stays valid at any attitude a third-party autopilot may
reach; eq. (1)-(2) (the Euler-rate map) are used by the controller, and the physics is
the same rigid body:

    m ξ̈ = m g e3 − T R e3 − K_t (ξ̇ − w) (+ R F_drag)    (eq. 10, docs/DESIGN.md §3.1, §10.2)
    J ϑ̇ = Γ − ϑ × Jϑ − K_r ϑ  (+ rotor terms, + M_drag)    (eq. 3, 5, docs/DESIGN.md §3.2, §3.7, §10.2)
    T_i = c_i k ω_i²,  Q_i = d_i b ω_i²,  Γ from the rotor geometry (eq. 6, docs/DESIGN.md §3.3)
    ω̇_i = (ω_cmd,i − ω_i) / τ_i  (first-order motor; τ_i = 0: ω follows the command)

`w` is the wind (NED) at the vehicle. `c_i` is 1 for every rotor in the ideal profile and
the coaxial loss factor for lower rotors in the realistic one, times a scenario's thrust
scale and fault efficiency (docs/DESIGN.md §10.3, §10.4); `d_i` the torque scale times
the efficiency. The drag model (rotor H-force and quadratic frame drag on the
air-relative velocity, docs/DESIGN.md §10.2) is on in the realistic profile and whenever
the air moves; the ideal profile is the paper's model exactly. `advance` also detects
crashes (docs/DESIGN.md §10.7).
"""
from __future__ import annotations

import math

import numpy as np

from octo_core.faults import CRASH_REASON_CODE
from octo_core.frames import euler_elements, rotation_matrix
from octo_core.jit import kernel
from octo_core.motor_law import LAW_LINEAR_SPEED, LAW_LINEAR_THRUST, command_speeds
from sitl.wind import A_SPEED, AIR_PARAMS, steady_wind_ned

STATE_POS = 0
STATE_VEL = 3
STATE_QUAT = 6
STATE_RATES = 10
STATE_ROTORS = 13
N_RIGID = 13

# Indices into the packed parameter vector built by `pack_parameters`. P_FD* are the
# frame's quadratic drag factors ½ ρ C_d A per body axis (kg/m), P_KD the rotor drag
# coefficient (N per rad/s per m/s); P_DRAG is 1 when the drag model is on.
# The steady wind's parameters (sitl.wind.steady_air_parameters) follow from P_AIR on.
(P_MASS, P_JXX, P_JYY, P_JZZ, P_KT, P_KR, P_G, P_K, P_B, P_WMIN, P_WMAX, P_JROT, P_LAW,
 P_DRAG, P_KD, P_FDX, P_FDY, P_FDZ, P_AIR) = range(19)
N_PARAMS = P_AIR + AIR_PARAMS
# Columns of the per-rotor geometry array: position from the centre of mass (body FRD, m),
# spin sign, thrust factor c_i, torque factor d_i, motor time constant τ_i (s).
G_X, G_Y, G_Z, G_SPIN, G_THRUST, G_TORQUE, G_TAU = range(7)

# The crash detector (docs/DESIGN.md §10.7): a touchdown faster than CRASH_SINK_M_S or
# tilted beyond CRASH_TILT_RAD, or leaving the flight volume (CRASH_RADIUS_M from the
# origin horizontally, CRASH_CEILING_M above it), or a state that stops being finite.
CRASH_SINK_M_S = 2.5
CRASH_TILT_RAD = math.radians(30.0)
CRASH_RADIUS_M = 1000.0
CRASH_CEILING_M = 500.0
CRASH_HARD_LANDING = CRASH_REASON_CODE["hard_landing"]
CRASH_TILTED_CONTACT = CRASH_REASON_CODE["tilted_contact"]
CRASH_LEFT_VOLUME = CRASH_REASON_CODE["left_flight_volume"]
CRASH_DIVERGED = CRASH_REASON_CODE["diverged"]


def pack_parameters(mass: float, inertia: tuple[float, float, float], kt: float, kr: float,
                    g: float, k: float, b: float, omega_min: float, omega_max: float,
                    rotor_inertia: float, linear_thrust_law: bool = False, drag: bool = False,
                    rotor_drag: float = 0.0, frame_drag: tuple[float, float, float] = (0.0, 0.0, 0.0),
                    steady_air: np.ndarray | None = None) -> np.ndarray:
    """Packed physical parameters for the kernels (indices P_*); `frame_drag` is ½ ρ C_d A per
    body axis, `steady_air` the steady wind (sitl.wind.steady_air_parameters; None: calm)."""
    air = np.zeros(AIR_PARAMS) if steady_air is None else np.asarray(steady_air, dtype=np.float64)
    return np.concatenate((np.array([mass, inertia[0], inertia[1], inertia[2], kt, kr, g, k, b,
                                     omega_min, omega_max, rotor_inertia,
                                     LAW_LINEAR_THRUST if linear_thrust_law else LAW_LINEAR_SPEED,
                                     1.0 if drag else 0.0, rotor_drag, *frame_drag], dtype=np.float64), air))


@kernel
def speed_command(u: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Rotor-speed commands for normalised motor commands u under the airframe's command law
    (octo_core.motor_law)."""
    out = np.empty(u.shape[0])
    command_speeds(u, p[P_LAW], p[P_WMIN], p[P_WMAX], out)
    return out


@kernel
def rotor_wrench(omega: np.ndarray, p: np.ndarray, geom: np.ndarray) -> np.ndarray:
    """[T, τφ, τθ, τψ] from rotor speeds: T_i = c_i k ω_i², torques r_i × (−T_i e3) and spin_i d_i b ω_i² (eq. 6)."""
    out = np.zeros(4)
    for i in range(omega.shape[0]):
        w2 = omega[i] * omega[i]
        ti = geom[i, G_THRUST] * p[P_K] * w2
        out[0] += ti
        out[1] -= geom[i, G_Y] * ti
        out[2] += geom[i, G_X] * ti
        out[3] += geom[i, G_SPIN] * geom[i, G_TORQUE] * p[P_B] * w2
    return out


@kernel
def drag_loads(x: np.ndarray, p: np.ndarray, geom: np.ndarray, wind: np.ndarray,
               r: np.ndarray) -> tuple[float, float, float, float, float, float]:
    """Drag force and moment in body FRD, (F3, M3), of the air-relative velocity (docs/DESIGN.md §10.2).

    Frame: F_j = −½ ρ (C_d A)_j v_j |v| per body axis at the centre of mass. Rotor i
    (H-force, as RotorPy and Gazebo's motor model): F_i = −k_d |ω_i| (v_i − (v_i·e3) e3),
    v_i = v + ϑ × r_i the air velocity at the hub, with its moment r_i × F_i. Scalars and a
    tuple, no arrays: RK4 calls this four times a physics step.
    """
    va0, va1, va2 = x[STATE_VEL] - wind[0], x[STATE_VEL + 1] - wind[1], x[STATE_VEL + 2] - wind[2]
    vb0 = r[0, 0] * va0 + r[1, 0] * va1 + r[2, 0] * va2
    vb1 = r[0, 1] * va0 + r[1, 1] * va1 + r[2, 1] * va2
    vb2 = r[0, 2] * va0 + r[1, 2] * va1 + r[2, 2] * va2
    speed = math.sqrt(vb0 * vb0 + vb1 * vb1 + vb2 * vb2)
    f0 = -p[P_FDX] * vb0 * speed
    f1 = -p[P_FDY] * vb1 * speed
    f2 = -p[P_FDZ] * vb2 * speed
    m0 = m1 = m2 = 0.0
    pr, qr, rr = x[STATE_RATES], x[STATE_RATES + 1], x[STATE_RATES + 2]
    for i in range(geom.shape[0]):
        rx, ry, rz = geom[i, G_X], geom[i, G_Y], geom[i, G_Z]
        kw = p[P_KD] * abs(x[STATE_ROTORS + i])
        fx = -kw * (vb0 + qr * rz - rr * ry)
        fy = -kw * (vb1 + rr * rx - pr * rz)
        f0 += fx
        f1 += fy
        m0 -= rz * fy
        m1 += rz * fx
        m2 += rx * fy - ry * fx
    return f0, f1, f2, m0, m1, m2


@kernel
def derivative(x: np.ndarray, omega_cmd: np.ndarray, p: np.ndarray, geom: np.ndarray,
               wind: np.ndarray) -> np.ndarray:
    """Time derivative of the full state for held rotor-speed commands and wind (eq. 3, 5, 6, 10)."""
    n = omega_cmd.shape[0]
    dx = np.zeros(x.shape[0])
    q = x[STATE_QUAT:STATE_QUAT + 4]
    pr, qr, rr = x[STATE_RATES], x[STATE_RATES + 1], x[STATE_RATES + 2]
    omega = x[STATE_ROTORS:STATE_ROTORS + n]

    # Motors: first order, or following the command exactly (τ_i = 0, ideal profile).
    domega = np.zeros(n)
    for i in range(n):
        tau_m = geom[i, G_TAU]
        if tau_m > 0.0:
            domega[i] = (omega_cmd[i] - omega[i]) / tau_m
            dx[STATE_ROTORS + i] = domega[i]

    wr = rotor_wrench(omega, p, geom)
    thrust = wr[0]

    # Translation, eq. (10) with world-frame drag on the air-relative velocity
    # (docs/DESIGN.md §3.1, §10.2): m ξ̈ = m g e3 − T R e3 − K_t (ξ̇ − w).
    r = rotation_matrix(q)
    m = p[P_MASS]
    for j in range(3):
        dx[STATE_POS + j] = x[STATE_VEL + j]
        dx[STATE_VEL + j] = -thrust * r[j, 2] / m - p[P_KT] * (x[STATE_VEL + j] - wind[j]) / m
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
    if p[P_DRAG] > 0.0:
        f0, f1, f2, m0, m1, m2 = drag_loads(x, p, geom, wind, r)
        for j in range(3):
            dx[STATE_VEL + j] += (r[j, 0] * f0 + r[j, 1] * f1 + r[j, 2] * f2) / m
        tx += m0
        ty += m1
        tz += m2
    dx[STATE_RATES + 0] = tx / jx
    dx[STATE_RATES + 1] = ty / jy
    dx[STATE_RATES + 2] = tz / jz
    return dx


@kernel
def rk4_step(x: np.ndarray, omega_cmd: np.ndarray, p: np.ndarray, geom: np.ndarray, dt: float,
             wind: np.ndarray) -> np.ndarray:
    """One classical fourth-order Runge-Kutta step of `derivative` (wind held), quaternion renormalised."""
    k1 = derivative(x, omega_cmd, p, geom, wind)
    k2 = derivative(x + 0.5 * dt * k1, omega_cmd, p, geom, wind)
    k3 = derivative(x + 0.5 * dt * k2, omega_cmd, p, geom, wind)
    k4 = derivative(x + dt * k3, omega_cmd, p, geom, wind)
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
def _touchdown_crash(x: np.ndarray) -> int:
    """Crash code of a touchdown with this state (0: a landing): too fast down, or too tilted."""
    if x[STATE_VEL + 2] > CRASH_SINK_M_S:
        return CRASH_HARD_LANDING
    # cos(tilt) is R[2, 2] = 1 − 2 (qx² + qy²)
    if 1.0 - 2.0 * (x[7] * x[7] + x[8] * x[8]) < math.cos(CRASH_TILT_RAD):
        return CRASH_TILTED_CONTACT
    return 0


@kernel
def _volume_crash(x: np.ndarray) -> int:
    """Crash code for a state outside the flight volume or not finite (0: inside)."""
    for j in range(x.shape[0]):
        if not math.isfinite(x[j]):
            return CRASH_DIVERGED
    if x[STATE_POS] * x[STATE_POS] + x[STATE_POS + 1] * x[STATE_POS + 1] > CRASH_RADIUS_M * CRASH_RADIUS_M \
            or -x[STATE_POS + 2] > CRASH_CEILING_M:
        return CRASH_LEFT_VOLUME
    return 0


@kernel
def advance(x: np.ndarray, omega_cmd: np.ndarray, p: np.ndarray, geom: np.ndarray,
            dt: float, n_steps: int, landed: bool, gusts: np.ndarray,
            wind_out: np.ndarray, override: np.ndarray) -> tuple[bool, int, int]:
    """Advance the state in place by up to `n_steps` RK4 steps with a ground plane at z = 0.

    Wind at step k: the steady wind at the vehicle's height (from P_AIR, sitl.wind) plus
    `gusts[k]` (turbulence and gusts, NED); the last step's wind is left in `wind_out`.
    The ground: while landed the body is held (no penetration, no sliding, no tipping)
    and only the motors evolve; it lifts off when the thrust's upward component exceeds
    the weight. A body that reaches z > 0 touches down inelastically, unless the
    touchdown is a crash. Returns (landed, crash code, steps taken): on a crash (code > 0)
    the integration stops after the step that crashed, the body at rest where it came to
    the ground (or, for the flight volume, where it left it). A finite `override[i]` replaces
    rotor i's command (a faulty motor: `off`, `stuck`, docs/DESIGN.md §10.4). Rotor-speed
    commands are clamped to [ω_min, ω_max] here.
    """
    n = omega_cmd.shape[0]
    cmd = np.empty(n)
    for i in range(n):
        wi = override[i] if math.isfinite(override[i]) else omega_cmd[i]
        cmd[i] = min(max(wi, p[P_WMIN]), p[P_WMAX])
    wind = np.zeros(3)
    air = p[P_AIR:]
    moving_air = air[A_SPEED] != 0.0
    for k in range(n_steps):
        if moving_air:
            s0, s1, s2 = steady_wind_ned(max(-x[STATE_POS + 2], 0.0), air)
            wind[0] = s0 + gusts[k, 0]
            wind[1] = s1 + gusts[k, 1]
            wind[2] = s2 + gusts[k, 2]
        else:
            for j in range(3):
                wind[j] = gusts[k, j]
        for i in range(n):
            if geom[i, G_TAU] <= 0.0:
                x[STATE_ROTORS + i] = cmd[i]
        if landed:
            wr = rotor_wrench(x[STATE_ROTORS:STATE_ROTORS + n], p, geom)
            r = rotation_matrix(x[STATE_QUAT:STATE_QUAT + 4])
            if wr[0] * r[2, 2] > p[P_MASS] * p[P_G]:
                landed = False
            else:
                xn = rk4_step(x, cmd, p, geom, dt, wind)
                for i in range(n):
                    x[STATE_ROTORS + i] = xn[STATE_ROTORS + i]
                continue
        xn = rk4_step(x, cmd, p, geom, dt, wind)
        crash = _volume_crash(xn)
        if crash == CRASH_DIVERGED:
            wind_out[:] = wind
            return landed, crash, k + 1
        x[:] = xn
        if crash > 0:
            wind_out[:] = wind
            return landed, crash, k + 1
        if x[STATE_POS + 2] > 0.0:
            crash = _touchdown_crash(x)
            x[STATE_POS + 2] = 0.0
            for j in range(3):
                x[STATE_VEL + j] = 0.0
                x[STATE_RATES + j] = 0.0
            landed = True
            if crash > 0:
                wind_out[:] = wind
                return landed, crash, k + 1
            _level_keep_yaw(x)
    wind_out[:] = wind
    return landed, 0, n_steps


@kernel
def advance_commands(x: np.ndarray, u: np.ndarray, p: np.ndarray, geom: np.ndarray, dt: float,
                     n_steps: int, landed: bool, gusts: np.ndarray, wind_out: np.ndarray,
                     override: np.ndarray) -> tuple[bool, int, int]:
    """`advance` for normalised motor commands u under the airframe's command law, in one call."""
    return advance(x, speed_command(u, p), p, geom, dt, n_steps, landed, gusts, wind_out, override)


@kernel
def specific_force_body(x: np.ndarray, p: np.ndarray, geom: np.ndarray, landed: bool,
                        wind: np.ndarray) -> np.ndarray:
    """Accelerometer reading (FRD, m/s²): (−T e3 − K_t Rᵀ(ξ̇ − w) + F_drag)/m in flight, −g e3 rotated on the ground."""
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
        vb = r[0, j] * (x[STATE_VEL] - wind[0]) + r[1, j] * (x[STATE_VEL + 1] - wind[1]) \
            + r[2, j] * (x[STATE_VEL + 2] - wind[2])
        out[j] = -p[P_KT] * vb / m
    out[2] -= wr[0] / m
    if p[P_DRAG] > 0.0:
        f0, f1, f2, _, _, _ = drag_loads(x, p, geom, wind, r)
        out[0] += f0 / m
        out[1] += f1 / m
        out[2] += f2 / m
    return out
