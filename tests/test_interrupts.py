"""Ctrl-C stops everything: `octo-sim demo`, `up` and `hil` interrupted at points through their run
leave no process behind, and the demo and the rehearsal say where their partial results are.

A few points each here (starting the children, waiting for the stack to be armable, flying);
benchmarks/interrupts.py runs the issue's 10 / 10 / 5 at random points.
"""
from __future__ import annotations

import signal

import pytest

from interrupt_trials import interrupt, octo_sim


@pytest.mark.parametrize("delay_s", [0.2, 2.5, 7.0])
def test_an_interrupted_demo_leaves_nothing_and_names_its_results(tmp_path, delay_s) -> None:
    out = tmp_path / "run"
    trial = interrupt(octo_sim("demo", "circle", "--duration", "8", "--out", str(out)), "flying circle",
                      delay_s, tmp_path)
    assert trial.left == [], trial.left
    if trial.returncode == 0:  # the flight finished before the signal (a fast machine): nothing to check
        return
    assert trial.returncode == 130, trial.stderr
    assert "interrupted;" in trial.last_line and str(out) in trial.last_line, trial.stderr


def test_sigterm_stops_a_demo_as_ctrl_c_does(tmp_path) -> None:
    out = tmp_path / "run"
    trial = interrupt(octo_sim("demo", "circle", "--duration", "8", "--out", str(out)), "flying circle",
                      3.0, tmp_path, sig=signal.SIGTERM)
    assert trial.left == [], trial.left
    assert trial.returncode in (0, 130), trial.stderr
    if trial.returncode == 130:
        assert str(out) in trial.last_line, trial.stderr


@pytest.mark.parametrize(("ready", "delay_s"), [("[octo-sitl]", 0.0), ("is up", 2.0)])
def test_an_interrupted_up_leaves_nothing(tmp_path, ready, delay_s) -> None:
    """As the autopilot starts (the plant has just said it listens), and once the stack is up."""
    trial = interrupt(octo_sim("up", "--instance", "171"), ready, delay_s, tmp_path)
    assert trial.left == [], trial.left
    assert trial.returncode in (0, 130), trial.stderr


def test_an_interrupted_rehearsal_leaves_nothing_and_names_its_results(tmp_path) -> None:
    out = tmp_path / "hil"
    trial = interrupt(octo_sim("hil", "circle", "--duration", "6", "--out", str(out)), "serial line:", 2.0,
                      tmp_path)
    assert trial.left == [], trial.left
    assert trial.returncode == 130, trial.stderr
    assert "interrupted;" in trial.last_line and str(out) in trial.last_line, trial.stderr
