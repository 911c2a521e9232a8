"""Ctrl-C stops everything: `octo-sim demo`, `up` and `hil` interrupted at points through their run
leave no process behind, and the demo and the rehearsal say where their partial results are.

A few points each here, found by what the command says rather than by a time (the demo while it
starts its children, while they come up, and in flight: its progress line starts with the
mission; `up` as the autopilot starts; the rehearsal as its processes start), SIGTERM at one of
them; `octo-sim up` stopped once it is up is tests/test_sim_up.py's. benchmarks/interrupts.py runs
the issue's 10 / 10 / 5 at random points.
"""
from __future__ import annotations

import signal

import pytest

from interrupt_trials import interrupt, octo_sim

FLYING = "  sim "  # the demo's progress line, printed from the mission's start on


@pytest.mark.parametrize(("ready", "delay_s", "sig"), [
    ("flying circle", 0.2, signal.SIGINT),  # the children starting
    ("flying circle", 2.5, signal.SIGTERM),  # the children coming up; SIGTERM stops it as Ctrl-C does
    (FLYING, 0.3, signal.SIGINT),  # in flight
])
def test_an_interrupted_demo_leaves_nothing_and_names_its_results(tmp_path, ready, delay_s, sig) -> None:
    out = tmp_path / "run"
    trial = interrupt(octo_sim("demo", "circle", "--duration", "8", "--out", str(out)), ready, delay_s, tmp_path,
                      sig=sig)
    assert trial.left == [], trial.left
    assert trial.returncode == 130, trial.stderr
    assert "interrupted;" in trial.last_line and str(out) in trial.last_line, trial.stderr


def test_an_up_interrupted_as_the_autopilot_starts_leaves_nothing(tmp_path) -> None:
    """The plant has just said it listens: the autopilot is being started."""
    trial = interrupt(octo_sim("up", "--instance", "171"), "[octo-sitl]", 0.0, tmp_path)
    assert trial.left == [], trial.left
    assert trial.returncode in (0, 130), trial.stderr


def test_an_interrupted_rehearsal_leaves_nothing_and_names_its_results(tmp_path) -> None:
    out = tmp_path / "hil"
    trial = interrupt(octo_sim("hil", "circle", "--duration", "6", "--out", str(out)), "serial line:", 2.0,
                      tmp_path)
    assert trial.left == [], trial.left
    assert trial.returncode == 130, trial.stderr
    assert "interrupted;" in trial.last_line and str(out) in trial.last_line, trial.stderr
