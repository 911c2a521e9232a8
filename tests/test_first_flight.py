"""The first flight a new user makes: the whole-stack demo with an empty numba cache (every kernel
compiled in the run) while two other processes keep both cores busy. It must pass every time:
the plant and the autopilot compile before they declare themselves ready, the demo starts the
flight script only once the autopilot reports its pre-arm checks passing, and the script
retries an arm refused for a transient reason. benchmarks/first_flight.py runs it ten times
from a fresh clone.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

OCTO_SIM = [sys.executable, "-m", "gcs_tools.orchestrator.sim_cli"]  # octo-sim, from this interpreter

BUSY = "while True: pass"
BOUND_S = 900.0  # cold compile of every kernel at a third of a core, then the flight


def test_cold_cache_whole_stack_demo_on_a_busy_machine(tmp_path: Path) -> None:
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba-cache"))
    hogs = [subprocess.Popen([sys.executable, "-c", BUSY]) for _ in range(2)]
    try:
        out = tmp_path / "run"
        r = subprocess.run([*OCTO_SIM, "demo", "circle", "--duration", "16",
                            "--out", str(out)], env=env, capture_output=True, text=True, timeout=BOUND_S)
    finally:
        for hog in hogs:
            hog.kill()
            hog.wait(timeout=10)
    assert r.returncode == 0, r.stdout + r.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["rms_position_error_m"] < 1e-3  # it flew the circle (RMS from 15 s), not just ended
    assert any((tmp_path / "numba-cache").rglob("*.nbi"))  # the kernels really were compiled in this run
