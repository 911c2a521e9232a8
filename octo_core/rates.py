"""The loop's rates: a fast loop (physics) must step a whole number of times per slow step.

The plant holds each command, and sends each state, over n physics steps; n must be a
whole number or the in-process loop and the simulator link would sample different
instants (docs/SITL.md, "The exchange").
"""
from __future__ import annotations

PHYSICS_RATE_HZ = 1000.0  # the plant's default RK4 rate (docs/DESIGN.md §3)
CONTROL_RATE_HZ = 500.0  # the ABSMC's default rate, and the simulator link's default exchange rate


def steps_per_period(fast_hz: float, slow_hz: float, fast_name: str, slow_name: str) -> int:
    """Steps of the `fast_hz` loop per step of the `slow_hz` one; ValueError (naming both
    rates) unless it is a whole number >= 1."""
    ratio = fast_hz / slow_hz
    n = int(round(ratio))
    if n < 1 or abs(ratio - n) > 1e-9:
        raise ValueError(f"{fast_name} {fast_hz} Hz must be a whole multiple of the {slow_name} {slow_hz} Hz")
    return n
