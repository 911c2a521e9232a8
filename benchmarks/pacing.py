"""How fast `octo-sim up` lives, as a ground station sees it: simulated seconds per wall second.

    .venv/bin/python benchmarks/pacing.py [--seconds 120] [--speeds 1,2,max] [--instance 180]

For each speed, starts `octo-sim up --speed S` (idle vehicle on the ground, the default
lockstep), listens on its API port for ATTITUDE (stamped with simulated time_boot_ms), and
prints the ratio of simulated to wall time over the window after a 5 s settling period.
The issue's target: 1.00x +- 2 % at the default speed.
"""
from __future__ import annotations

import argparse
import signal
import subprocess
import sys
import time

from gcs_tools.udp_listen import udp_messages
from octo_core.ports import StackPorts

SETTLE_S = 5.0
UP_BOUND_S = 180.0


def measure(speed: str, seconds: float, instance: int) -> float | None:
    """Simulated / wall seconds of an idle `octo-sim up --speed speed`, from its ATTITUDE stamps."""
    argv = [sys.executable, "-m", "gcs_tools.orchestrator.sim_cli", "up", "--instance", str(instance), "--speed", speed,
            "--no-bridge"]
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    stamps: list[tuple[float, float]] = []
    try:
        first: float | None = None
        for m in udp_messages(StackPorts.for_instance(instance).api_remote, UP_BOUND_S + seconds):
            now = time.monotonic()
            if m is not None and m.get_type() == "ATTITUDE":
                first = now if first is None else first
                if now - first >= SETTLE_S:
                    stamps.append((now, m.time_boot_ms / 1e3))
            if first is not None and now - first >= SETTLE_S + seconds:
                break
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
    if len(stamps) < 2:
        return None
    (w0, t0), (w1, t1) = stamps[0], stamps[-1]
    return (t1 - t0) / (w1 - w0)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seconds", type=float, default=120.0,
                   help="wall seconds measured per speed (default: %(default)s)")
    p.add_argument("--speeds", default="1,2,max", help="speeds to try, comma-separated (default: %(default)s)")
    p.add_argument("--instance", type=int, default=180, help="octo-sim up --instance (default: %(default)s)")
    args = p.parse_args()
    print("speed   simulated s per wall s")
    for speed in args.speeds.split(","):
        rtf = measure(speed, args.seconds, args.instance)
        text = "no telemetry" if rtf is None else f"{rtf:.4f}x"
        if rtf is not None and speed != "max":
            text += f"  ({(rtf / float(speed) - 1) * 100:+.2f} % of the asked speed)"
        print(f"{speed:>5}   {text}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
