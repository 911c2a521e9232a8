"""A new user's first flight, N times: the README's first command from a fresh clone, each run with
an empty numba cache, while other processes keep the cores busy.

    .venv/bin/python benchmarks/first_flight.py [--runs 10] [--hogs 2] [--keep DIR]

Clones this repository (its committed HEAD) into a temporary folder, times the install
(`python3 -m venv .venv && .venv/bin/pip install -e .`) on a quiet machine, then runs
`.venv/bin/octo-sim demo circle` --runs times, each with NUMBA_CACHE_DIR pointing at a new
folder (every kernel compiled in the run) and --hogs busy loops running. The first run is
also timed quiet, install included, against the README's "under 3 minutes". Prints one line
per run and the count that succeeded (the issue's target: 10 of 10 with 2 hogs).
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BUSY = "while True: pass"
RUN_BOUND_S = 900.0


def sh(cmd: str, cwd: Path, env: dict[str, str] | None = None) -> tuple[int, float, str]:
    t0 = time.monotonic()
    r = subprocess.run(cmd, shell=True, cwd=cwd, env=env, capture_output=True, text=True, timeout=RUN_BOUND_S)
    return r.returncode, time.monotonic() - t0, r.stdout + r.stderr


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", type=int, default=10, help="busy, cold-cache runs (default: %(default)s)")
    p.add_argument("--hogs", type=int, default=2, help="busy loops during those runs (default: %(default)s)")
    p.add_argument("--keep", metavar="DIR", default=None,
                   help="clone into DIR and keep it (default: a temporary folder)")
    args = p.parse_args()
    base = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="first-flight-"))
    clone = base / "clone"
    subprocess.run(["git", "clone", "-q", str(ROOT), str(clone)], check=True)
    code, install_s, text = sh("python3 -m venv .venv && .venv/bin/pip install -q -e .", clone)
    if code != 0:
        print(text)
        return 1
    env = dict(os.environ, NUMBA_CACHE_DIR=str(base / "cache-quiet"))
    code, quiet_s, text = sh(".venv/bin/octo-sim demo circle --out runs/quiet", clone, env)
    print(f"quiet machine: install {install_s:.0f} s + first flight {quiet_s:.0f} s = {install_s + quiet_s:.0f} s "
          f"({'ok' if code == 0 else 'FAILED'}; target under 180 s)", flush=True)
    if code != 0:
        print(text[-2000:])
    ok = 0
    for i in range(args.runs):
        env = dict(os.environ, NUMBA_CACHE_DIR=str(base / f"cache-{i}"))
        hogs = [subprocess.Popen([sys.executable, "-c", BUSY]) for _ in range(args.hogs)]
        try:
            code, wall, text = sh(f".venv/bin/octo-sim demo circle --out runs/busy-{i}", clone, env)
        finally:
            for hog in hogs:
                hog.kill()
                hog.wait()
        ok += code == 0
        last = [line for line in text.splitlines() if line.strip()][-1:] or [""]
        print(f"run {i + 1:2}/{args.runs}: {'ok    ' if code == 0 else 'FAILED'} {wall:6.1f} s  {last[0][:100]}",
              flush=True)
    print(f"\n{ok} of {args.runs} cold-cache first flights succeeded with {args.hogs} busy loops "
          f"(install {install_s:.0f} s; quiet first flight {quiet_s:.0f} s)")
    return 0 if ok == args.runs else 1


if __name__ == "__main__":
    sys.exit(main())
