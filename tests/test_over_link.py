"""`octo-sim demo` over the simulator link: two processes, the same artefacts, clear failures."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gcs_tools.orchestrator.inprocess import RunConfig, run_in_process
from gcs_tools.orchestrator.launcher import ChildFailed
from gcs_tools.orchestrator.over_link import run_over_link
from octo_core.timeseries import TIMESERIES_COLUMNS, read_csv


def test_demo_over_the_link_writes_the_in_process_artefacts_and_matches(tmp_path: Path) -> None:
    out = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "gcs_tools.orchestrator.sim_cli", "demo", "circle", "--duration", "4",
                           "--sim-link-only", "--out", str(out)], capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr[-2000:]
    for name in ("timeseries.csv", "plant.csv", "metrics.json", "path_3d.png", "tracking.png",
                 "errors.png", "thrusts.png"):
        assert (out / name).stat().st_size > 0, name
    link = read_csv(out / "timeseries.csv")
    assert list(link)[:len(TIMESERIES_COLUMNS)] == list(TIMESERIES_COLUMNS)
    ref = run_in_process(RunConfig(case="circle", duration=4.0)).columns
    n = min(len(ref["t"]), len(link["t"]))
    assert n >= 1990
    diff = np.sqrt(sum((ref[c][:n] - link[c][:n]) ** 2 for c in ("x", "y", "z")))
    assert np.sqrt(np.mean(diff ** 2)) <= 1e-4
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["case"] == "circle" and metrics["real_time_factor"] > 0  # the autopilot's own timing


def test_a_process_that_fails_is_named_with_its_last_lines(tmp_path: Path) -> None:
    bad = RunConfig(case="step", duration=1.0, epsilon=-1.0)  # the autopilot refuses a negative epsilon
    with pytest.raises(ChildFailed, match="octo-autopilot") as info:
        run_over_link(bad, tmp_path)
    assert "last lines" in str(info.value)
