"""Rotor fault detection and the reallocation it implies, as every runner flies it.

`RotorFaultDetection` owns the ESC-telemetry monitor (autopilot.vehicle.rotor_health,
docs/DESIGN.md §11.2) and, on every change of the failed set, gives the controller the rotor
efficiencies that follow (autopilot.control.reconfiguration, §11.4). The runners (the
simulator link's, the in-process ones) call `after_tick` after each answer, with the motor
commands just sent and the ESC speeds when fresh ones came; the changes go on to the
Commander (its messages and reactions) where there is one.
"""
from __future__ import annotations

import numpy as np

from autopilot.control.absmc import AbsmcController
from autopilot.control.reconfiguration import rotor_efficiency
from autopilot.vehicle.rotor_health import RotorHealthMonitor

Changes = list[tuple[int, str]]


class RotorFaultDetection:
    """Detectors of failed rotors, and the controller's allocation kept over the healthy ones."""

    def __init__(self, controller: AbsmcController) -> None:
        self.controller = controller
        self.esc = RotorHealthMonitor(controller.airframe)
        self.failed: dict[int, str] = {}  # rotor (1-based): fault kind

    def after_tick(self, t: float, motors: np.ndarray | None, esc_speeds: np.ndarray | None) -> Changes:
        """The answer just sent at time t (motor commands, None while disarmed) and the ESC
        speeds (rad/s) that came with t, None when none did; returns the health changes."""
        return self._apply(self.esc.update(t, motors, esc_speeds))

    def hold(self, times: np.ndarray, motors: np.ndarray) -> None:
        """`after_tick` without ESC speeds for a block of ticks at once (rows of motor commands)."""
        self.esc.hold(times, motors)

    def reset(self) -> Changes:
        """A new flight: forget every failure and give the controller all its rotors back."""
        return self._apply(self.esc.reset())

    def _apply(self, changes: Changes) -> Changes:
        if changes:
            for rotor, kind in changes:
                if kind:
                    self.failed[rotor] = kind
                else:
                    self.failed.pop(rotor, None)
            self.controller.set_rotor_efficiency(rotor_efficiency(self.controller.airframe.n_rotors, self.failed))
        return changes
