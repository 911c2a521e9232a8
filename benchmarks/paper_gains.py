"""What the paper's own gains (eq. 47, resized) give, and which of their parts decide it.

Flies both cases in-process with the `paper` preset and with one change at a time, and
prints tilt, final error, RMS over the last half and chattering. Not a test: it documents
why the tuned `default` preset exists (docs/DESIGN.md §5).

    python benchmarks/paper_gains.py
"""
from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np

import autopilot.control.gains as gains_mod
from gcs_tools.orchestrator.inprocess import RunConfig, run_in_process

VARIANTS: dict[str, dict] = {
    "paper (eq. 47: A3 = 2, sgn)": {},
    "paper, eps = 0.02": {"epsilon": 0.02},
    "paper, A3 = 100": {"A3": 100.0},
    "paper, A3 = 100, eps = 0.02": {"A3": 100.0, "epsilon": 0.02},
    "paper, A3 = 100, eps = 0.02, attitude 5x": {
        "A3": 100.0, "epsilon": 0.02, "A": (2, 2, 10, 10, 2, 2),
        "gamma": (0.5, 0.5, 10, 10, 0.5, 0.5), "gamma_min": (0.5, 0.5, 10, 10, 0.5, 0.5)},
}


def main() -> None:
    argparse.ArgumentParser(description=__doc__.split("\n\n")[0]).parse_args()  # --help, no options
    print(f"{'variant':44s} {'case':6s} {'tilt max':>9s} {'final |e|':>10s} {'RMS 2nd half':>13s} {'chatter':>9s}")
    for name, over in VARIANTS.items():
        gains_mod.PRESETS["study"] = replace(gains_mod.PAPER, name="study", **over)
        for case in ("step", "circle"):
            c = run_in_process(RunConfig(case=case, gains="study")).columns
            half = len(c["t"]) // 2
            tilt = np.degrees(np.arccos(np.cos(c["roll"]) * np.cos(c["pitch"])))
            e = np.sqrt((c["x"] - c["x_ref"]) ** 2 + (c["y"] - c["y_ref"]) ** 2 + (c["z"] - c["z_ref"]) ** 2)
            thrust = np.column_stack([c[f"T{i}"] for i in range(1, 9)])
            chatter = np.mean(np.abs(np.diff(thrust[half:], axis=0)))
            print(f"{name:44s} {case:6s} {tilt.max():8.1f}° {e[-1]:9.4f}m {np.sqrt(np.mean(e[half:] ** 2)):12.4f}m "
                  f"{chatter:8.4f}N")


if __name__ == "__main__":
    main()
