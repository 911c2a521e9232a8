"""Ctrl-C at random points: how many `octo-sim demo`, `up` and `hil` runs leave a process behind.

    .venv/bin/python benchmarks/interrupts.py [--demo 10] [--up 10] [--hil 5] [--seed 1]

Each run gets SIGINT at a random point (uniform over the run's usual span, seeded), then every
process that inherited the run's tag is looked for in /proc. Prints one line per run and the
totals: processes left (target 0) and, for the demo and the rehearsal, runs whose last line
did not name where the partial results are.
"""
from __future__ import annotations

import argparse
import random
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from interrupt_trials import interrupt, octo_sim  # noqa: E402

# (command, the text after which the delay counts, the span of delays in s)
KINDS = {
    "demo": (lambda out: octo_sim("demo", "circle", "--duration", "10", "--out", str(out)), "flying circle", 15.0),
    "up": (lambda _out: octo_sim("up", "--instance", "173"), "", 10.0),
    "hil": (lambda out: octo_sim("hil", "circle", "--duration", "8", "--out", str(out)), "serial line:", 10.0),
}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--demo", type=int, default=10, help="interrupted demos (default: %(default)s)")
    p.add_argument("--up", type=int, default=10, help="interrupted `octo-sim up` runs (default: %(default)s)")
    p.add_argument("--hil", type=int, default=5, help="interrupted rehearsals (default: %(default)s)")
    p.add_argument("--seed", type=int, default=1, help="seed of the random points (default: %(default)s)")
    args = p.parse_args()
    rng = random.Random(args.seed)
    totals: dict[str, list[int]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for kind in ("demo", "up", "hil"):
            make, ready, span = KINDS[kind]
            left = unnamed = 0
            for i in range(getattr(args, kind)):
                out = Path(tmp) / f"{kind}-{i}"
                delay = rng.uniform(0.0, span)
                trial = interrupt(make(out), ready, delay, Path(tmp))
                named = kind == "up" or trial.returncode == 0 or str(out) in trial.last_line
                left += len(trial.left)
                unnamed += not named
                print(f"{kind:4} #{i + 1:2}  SIGINT at +{delay:5.2f} s  exit {trial.returncode}  "
                      f"left {len(trial.left)}  {'' if named else 'NO PATH  '}{trial.last_line[:90]}", flush=True)
            totals[kind] = [getattr(args, kind), left, unnamed]
    print("\nkind  runs  processes left  results path missing")
    for kind, (runs, left, unnamed) in totals.items():
        print(f"{kind:4}  {runs:4}  {left:14}  {unnamed if kind != 'up' else '-':>20}")
    return 0 if all(t[1] == 0 and t[2] == 0 for t in totals.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
