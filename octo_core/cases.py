"""The paper's two flights by name, and how long each flies unless told (every program's default).

Case 1, "step": a step in position and yaw; Case 2, "circle": a 0.25 m circle of 10 s period
at 5 m (autopilot.control.references has the trajectories). The default durations leave the
metrics' RMS window (gcs_tools.runs.metrics: from 10 s for the step, 15 s for the circle) a
long stretch: 20 s for the step, four turns of the circle.
"""
from __future__ import annotations

PAPER_CASES = ("step", "circle")
DEFAULT_DURATION_S = {"step": 20.0, "circle": 40.0}


def default_duration(case: str) -> float:
    """Simulated seconds a case flies unless told otherwise; ValueError naming the cases for another name."""
    try:
        return DEFAULT_DURATION_S[case]
    except KeyError:
        raise ValueError(f"unknown case {case!r}; choose from {PAPER_CASES}") from None
