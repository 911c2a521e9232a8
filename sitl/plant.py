"""The octorotor plant: the airframe's physics behind a small stateful interface.

`Plant.step(u)` takes normalised motor commands (the airframe's command law turns them
into rotor-speed commands) and advances one physics step; `truth()` and `measured()`
return what a perfect and a realistic state estimator would report. All physics lives in
`sitl.dynamics`; this class only owns the state, the profile and the random generator.

Profiles (documented in README "Plant profiles"):
- ``ideal``: the paper's model. Motors follow their commands instantly, every rotor
  gives k ω², no rotor inertia, no sensor noise.
- ``realistic``: what the controller does not know exactly. First-order motors with the
  airframe's time constant, lower rotors of each coaxial pair lose
  (1 − lower_rotor_thrust_factor) of their thrust, rotor inertia (reaction and
  gyroscopic torques), and state-estimate errors from an explicit seed (`NOISE_SIGMA`):
  first-order Gauss-Markov processes, because an estimator's output error is correlated
  over its filter time, not white per sample.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from octo_core.airframe import Airframe
from octo_core.rates import PHYSICS_RATE_HZ
from octo_core.state import VehicleState
from sitl import dynamics as dyn

PROFILES = ("ideal", "realistic")


@dataclass(frozen=True)
class NoiseSigma:
    """Stationary 1-σ of the state-estimate errors and their correlation time (realistic profile)."""

    position_m: float = 0.002
    velocity_m_s: float = 0.01
    attitude_rad: float = 0.001
    rates_rad_s: float = 0.003
    correlation_time_s: float = 0.05


NOISE_SIGMA = NoiseSigma()


def _noise_sigmas(nz: NoiseSigma) -> np.ndarray:
    """The 12 error sigmas: position, velocity, attitude, rates, 3 axes each."""
    return np.repeat([nz.position_m, nz.velocity_m_s, nz.attitude_rad, nz.rates_rad_s], 3)


class Plant:
    """Coaxial octorotor with a ground plane; fixed-step RK4 at `rate_hz` (1 kHz default)."""

    def __init__(self, airframe: Airframe, profile: str = "ideal", seed: int = 0,
                 mass_scale: float = 1.0, rate_hz: float = PHYSICS_RATE_HZ) -> None:
        if profile not in PROFILES:
            raise ValueError(f"profile must be one of {PROFILES}, got {profile!r}")
        if not (mass_scale > 0 and np.isfinite(mass_scale)):
            raise ValueError(f"mass_scale must be a positive number, got {mass_scale!r}")
        if not (rate_hz > 0 and np.isfinite(rate_hz)):
            raise ValueError(f"rate_hz must be a positive number, got {rate_hz!r}")
        self.airframe = airframe
        self.profile = profile
        self.seed = seed
        self.mass_scale = mass_scale
        self.dt = 1.0 / rate_hz
        realistic = profile == "realistic"
        a = airframe
        self.params = dyn.pack_parameters(
            mass=a.mass_kg * mass_scale, inertia=a.inertia_kg_m2, kt=a.translational_drag,
            kr=a.rotational_drag, g=a.gravity, k=a.thrust_coefficient, b=a.drag_coefficient,
            omega_min=a.omega_min, omega_max=a.omega_max,
            motor_tau=a.motor_time_constant_s if realistic else 0.0,
            rotor_inertia=a.rotor_inertia_kg_m2 if realistic else 0.0,
            linear_thrust_law=a.command_law == "linear_thrust")
        factor = np.where(a.lower_mask > 0, a.lower_rotor_thrust_factor, 1.0) if realistic \
            else np.ones(a.n_rotors)
        self.geometry = np.column_stack((
            [r.position_m[0] for r in a.rotors], [r.position_m[1] for r in a.rotors],
            a.spins, factor)).astype(np.float64)
        self.noise = NOISE_SIGMA if realistic else None
        self.reset()

    def warm_up(self) -> None:
        """Compile (or load from numba's cache) the physics kernels now, then start over at rest:
        the first step of a flight must not pause for a cold compile while an autopilot waits
        for its state (docs/DESIGN.md, "The first flight cannot race")."""
        self.step(np.zeros(self.airframe.n_rotors), 1)
        self.measured_array()
        self.reset()

    def reset(self, position_ned: np.ndarray | None = None) -> None:
        """Back at rest on the ground (or at `position_ned`, hovering, for tests), t = 0."""
        n = self.airframe.n_rotors
        self.x = np.zeros(dyn.N_RIGID + n)
        self.x[dyn.STATE_QUAT] = 1.0
        self.landed = True
        if position_ned is not None:
            self.x[0:3] = position_ned
            self.landed = bool(position_ned[2] >= 0.0)
        self.step_count = 0
        self.rng = np.random.default_rng(self.seed)
        self._noise_state = np.zeros(12)  # position, velocity, attitude, rates errors
        self._noise_t: float | None = None
        if self.noise is not None:  # start from the stationary distribution
            self._noise_state = self.rng.normal(0.0, 1.0, 12) * _noise_sigmas(self.noise)

    def _estimate_error(self, nz: NoiseSigma) -> np.ndarray:
        """Advance the Gauss-Markov errors to the current time: n ← a n + √(1−a²) σ w, a = e^(−Δt/τ)."""
        t = self.t
        if self._noise_t is not None and t > self._noise_t:
            a = np.exp(-(t - self._noise_t) / nz.correlation_time_s)
            self._noise_state = a * self._noise_state + np.sqrt(1.0 - a * a) * \
                _noise_sigmas(nz) * self.rng.normal(0.0, 1.0, 12)
        self._noise_t = t
        return self._noise_state

    @property
    def t(self) -> float:
        """Simulated time in s (exact multiple of dt)."""
        return self.step_count * self.dt

    @property
    def rotor_speeds(self) -> np.ndarray:
        return self.x[dyn.STATE_ROTORS:]

    def set_rotor_speeds(self, omega: np.ndarray) -> None:
        """Set the rotors' actual speeds (tests and initial conditions)."""
        self.x[dyn.STATE_ROTORS:] = omega

    def step(self, motor_commands: np.ndarray, n_steps: int = 1) -> None:
        """Advance `n_steps` physics steps holding normalised commands u ∈ [0, 1] per rotor."""
        self.step_omega(dyn.speed_command(np.asarray(motor_commands, dtype=np.float64), self.params), n_steps)

    def step_omega(self, omega_cmd: np.ndarray, n_steps: int = 1) -> None:
        """Advance `n_steps` physics steps holding rotor-speed commands (rad/s)."""
        self.landed = dyn.advance(self.x, omega_cmd, self.params, self.geometry,
                                  self.dt, n_steps, self.landed)
        self.step_count += n_steps

    def truth_array(self) -> np.ndarray:
        """Ground truth packed as the controller kernel reads it: [pos3, vel3, quat4, rates3]."""
        return self.x[:dyn.N_RIGID].copy()

    def measured_array(self) -> np.ndarray:
        """Estimate as the controller sees it: truth plus this profile's noise (ideal: truth)."""
        x = self.truth_array()
        if self.noise is None:
            return x
        err = self._estimate_error(self.noise)
        x[0:6] += err[0:6]
        dq = 0.5 * err[6:9]  # small-angle attitude error
        q = x[6:10]
        w, qx, qy, qz = q
        x[6:10] = q + np.array([-qx * dq[0] - qy * dq[1] - qz * dq[2],
                                w * dq[0] + qy * dq[2] - qz * dq[1],
                                w * dq[1] + qz * dq[0] - qx * dq[2],
                                w * dq[2] + qx * dq[1] - qy * dq[0]])
        x[6:10] /= np.linalg.norm(x[6:10])
        x[10:13] += err[9:12]
        return x

    def _state(self, arr: np.ndarray) -> VehicleState:
        return VehicleState(
            t=self.t, position_ned=arr[0:3].copy(), velocity_ned=arr[3:6].copy(),
            quaternion=arr[6:10].copy(), body_rates=arr[10:13].copy(),
            accel_body=dyn.specific_force_body(self.x, self.params, self.geometry, self.landed),
            rotor_speeds=self.rotor_speeds.copy(), landed=self.landed)

    def truth(self) -> VehicleState:
        """Ground truth."""
        return self._state(self.truth_array())

    def measured(self) -> VehicleState:
        """What a state estimator would report (truth + the profile's noise)."""
        return self._state(self.measured_array())
