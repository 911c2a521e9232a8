"""Soak: `octo-sim up` for hours of simulated time, a circle mission every N simulated minutes,
every process's resident memory sampled. Target (issue 8): each within 10 MB of its value
after the first simulated minute.

Starts `octo-sim up --instance I` (plus --up-args, e.g. "--speed max" where that exists; by
default the stack's own pacing), reads the simulated time from the autopilot's ATTITUDE on
the API port (instance I's, octo_core.ports; released while `octo-gcs fly circle --instance I` runs there),
flies the circle at the first simulated minute and every --every-min after, and samples
VmRSS (/proc/PID/status) of the stack's process and all its descendants every --sample-s
of wall time. Prints progress, a table (RSS after the first minute, max, end) and writes
every sample to a CSV.

    python benchmarks/soak.py [--hours 8] [--every-min 10] [--instance 0] [--up-args "--speed max"]
                              [--sample-s 30] [--csv soak.csv] [--tolerance-mb 10]

Exit code 0 when every process stayed within the tolerance and every flight completed, 1 otherwise.
"""
from __future__ import annotations

import argparse
import csv
import os
import shlex
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from gcs_tools.udp_listen import udp_messages  # noqa: E402
from octo_core.ports import StackPorts  # noqa: E402

BASELINE_SIM_S = 60.0  # the target's "after the first minute"
START_TIMEOUT_S = 180.0  # wall: until the first ATTITUDE (cold numba cache included)
IDLE_POLL_S = 0.5  # wall: between reads of the simulated clock while no flight runs
CLOCK_READ_S = 2.0  # wall: the longest one read of the simulated clock waits for ATTITUDE
FLY_TIMEOUT_S = 900.0  # wall: one `octo-gcs fly circle`, bounded
STOP_TIMEOUT_S = 20.0
NAMES = (("sitl.server", "octo-sitl"), ("autopilot.main", "octo-autopilot"), ("bridge", "octo-gcs bridge"),
         ("sim_cli", "octo-sim up"), ("octo-sim", "octo-sim up"))


def children_of(pid: int) -> list[int]:
    """`pid` and every descendant now alive (from /proc/*/stat's parent pids)."""
    parent: dict[int, int] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                stat = Path(f"/proc/{entry}/stat").read_text()
            except OSError:
                continue
            parent[int(entry)] = int(stat.rsplit(")", 1)[1].split()[1])
    tree, todo = [], [pid]
    while todo:
        p = todo.pop()
        tree.append(p)
        todo += [c for c, pp in parent.items() if pp == p]
    return tree


def rss_kb(pid: int) -> int | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        pass
    return None


def process_name(pid: int) -> str:
    try:
        cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return f"pid {pid}"
    return next((name for marker, name in NAMES if marker in cmd), cmd.split(" ", 1)[0].rsplit("/", 1)[-1])


class SimClock:
    """The simulated time of the autopilot's latest ATTITUDE, read on the API port."""

    def __init__(self, port: int) -> None:
        self.port = port
        self.t_s: float | None = None

    def read(self, wait_s: float = CLOCK_READ_S) -> float | None:
        """Listen up to `wait_s` for an ATTITUDE; the newest simulated time seen (or the last known)."""
        try:
            for msg in udp_messages(self.port, wait_s):
                if msg is not None and msg.get_type() == "ATTITUDE":
                    self.t_s = msg.time_boot_ms / 1e3
                    return self.t_s
        except OSError as exc:  # the port is taken for a moment (another program's): try next time
            print(f"soak: cannot listen on UDP {self.port} ({exc.strerror}); simulated time unknown this time",
                  flush=True)
        return self.t_s


@dataclass
class Series:
    """One process's RSS samples (kB)."""

    name: str
    pid: int
    baseline: int | None = None
    samples: list[int] = field(default_factory=list)


def sample(root: int, sim_s: float | None, wall_s: float, series: dict[int, Series], writer) -> list[int]:
    """Sample the RSS of `root` and its descendants, write them; the pids sampled."""
    alive = []
    for pid in children_of(root):
        kb = rss_kb(pid)
        if kb is None:
            continue
        s = series.setdefault(pid, Series(process_name(pid), pid))
        s.samples.append(kb)
        if s.baseline is None and sim_s is not None and sim_s >= BASELINE_SIM_S:
            s.baseline = kb
        writer.writerow([f"{wall_s:.1f}", "" if sim_s is None else f"{sim_s:.1f}", s.name, pid, kb])
        alive.append(pid)
    return alive


def table(series: dict[int, Series], tolerance_mb: float) -> tuple[str, bool]:
    rows = [f"{'process':<16} {'pid':>7} {'after 1 min':>12} {'max':>10} {'end':>10} {'end - 1 min':>12}"]
    ok = True
    for s in series.values():
        base = s.baseline if s.baseline is not None else s.samples[0]
        grown_mb = (max(s.samples) - base) / 1024
        ok &= grown_mb <= tolerance_mb
        rows.append(f"{s.name:<16} {s.pid:>7} {base / 1024:>9.1f} MB {max(s.samples) / 1024:>7.1f} MB "
                    f"{s.samples[-1] / 1024:>7.1f} MB {(s.samples[-1] - base) / 1024:>+9.1f} MB")
    return "\n".join(rows), ok


def main() -> int:
    # a soak is stopped by Ctrl-C or a plain kill; both stop its stack (started from a script,
    # SIGINT may arrive ignored)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--hours", type=float, default=8.0, help="simulated hours (default: %(default)s)")
    p.add_argument("--every-min", type=float, default=10.0,
                   help="simulated minutes between circle missions (default: %(default)s)")
    p.add_argument("--instance", type=int, default=0, help="octo-sim up --instance (default: %(default)s)")
    p.add_argument("--up-args", default="", help='more options for octo-sim up, e.g. "--speed max"')
    p.add_argument("--sample-s", type=float, default=30.0, help="wall seconds between samples (default: %(default)s)")
    p.add_argument("--csv", type=Path, default=Path("soak.csv"), help="samples (default: %(default)s)")
    p.add_argument("--tolerance-mb", type=float, default=10.0, help="allowed growth (default: %(default)s)")
    args = p.parse_args()
    if not (args.hours > 0 and args.every_min > 0 and args.sample_s > 0):
        p.error("--hours, --every-min and --sample-s must be > 0")

    clock = SimClock(StackPorts.for_instance(args.instance).api_remote)
    up_argv = [sys.executable, "-m", "gcs_tools.orchestrator.sim_cli", "up", "--instance", str(args.instance),
               *shlex.split(args.up_args)]
    fly_argv = [sys.executable, "-m", "gcs_tools.gcs_cli", "fly", "circle", "--instance", str(args.instance)]
    end_s, every_s = args.hours * 3600.0, args.every_min * 60.0
    log_path = args.csv.with_suffix(".up.log")
    print(f"soak: {' '.join(up_argv[2:])}: {args.hours:g} simulated h, circle every {args.every_min:g} min; "
          f"stack output in {log_path}", flush=True)
    series: dict[int, Series] = {}
    flights: list[tuple[float, int, float]] = []  # (simulated start, exit code, wall seconds)
    wall0 = time.monotonic()
    with log_path.open("w") as log, args.csv.open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["wall_s", "sim_s", "process", "pid", "rss_kb"])
        up = subprocess.Popen(up_argv, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
        fly: subprocess.Popen | None = None
        try:
            while clock.read() is None:
                if up.poll() is not None or time.monotonic() - wall0 > START_TIMEOUT_S:
                    print(f"soak: error: no ATTITUDE from the stack (see {log_path})", file=sys.stderr)
                    return 1
            next_fly, next_sample = BASELINE_SIM_S, 0.0
            fly_start = (0.0, 0.0)  # (simulated, wall) when the running flight started
            while True:
                # the API port is the flight's while it runs: the clock is read between flights
                t = clock.read() if fly is None else clock.t_s
                if t is None or (fly is None and t >= end_s):
                    break
                if up.poll() is not None:
                    print(f"soak: error: octo-sim up exited {up.returncode} (see {log_path})", file=sys.stderr)
                    return 1
                wall = time.monotonic() - wall0
                due_to_fly = fly is None and t >= next_fly
                if wall >= next_sample or (due_to_fly and not flights):  # the baseline before the first flight
                    alive = sample(up.pid, t, wall, series, writer)
                    fh.flush()
                    next_sample = wall + args.sample_s
                    rss = ", ".join(f"{series[pid].name} {series[pid].samples[-1] / 1024:.1f}" for pid in alive)
                    print(f"soak: wall {wall / 60:6.1f} min, simulated {t / 3600:6.3f} h "
                          f"({t / max(wall, 1e-9):.1f}x), {len(flights)} flights; RSS MB: {rss}", flush=True)
                if due_to_fly:
                    fly = subprocess.Popen(fly_argv, stdout=log, stderr=subprocess.STDOUT)
                    fly_start = (t, time.monotonic())
                elif fly is None:
                    time.sleep(IDLE_POLL_S)
                else:
                    try:
                        rc = fly.wait(timeout=min(1.0, max(0.0, next_sample - wall)))
                    except subprocess.TimeoutExpired:
                        if time.monotonic() - fly_start[1] < FLY_TIMEOUT_S:
                            continue
                        fly.kill()
                        rc = fly.wait(timeout=STOP_TIMEOUT_S)
                    flights.append((fly_start[0], rc, time.monotonic() - fly_start[1]))
                    fly = None
                    print(f"soak: circle at simulated {fly_start[0] / 60:.1f} min: "
                          f"{'completed' if rc == 0 else f'FAILED (exit {rc})'} in {flights[-1][2]:.0f} s wall",
                          flush=True)
                    while next_fly <= (clock.read() or t):
                        next_fly += every_s
            sample(up.pid, clock.t_s, time.monotonic() - wall0, series, writer)
        finally:
            if fly is not None and fly.poll() is None:
                fly.kill()
                fly.wait(timeout=STOP_TIMEOUT_S)
            if up.poll() is None:
                os.killpg(up.pid, signal.SIGINT)  # octo-sim up stops its children on Ctrl-C
                try:
                    up.wait(timeout=STOP_TIMEOUT_S)
                except subprocess.TimeoutExpired:
                    os.killpg(up.pid, signal.SIGKILL)
                    up.wait(timeout=STOP_TIMEOUT_S)
    text, ok = table(series, args.tolerance_mb)
    failed = [f for f in flights if f[1] != 0]
    print(f"\nsoak: {(clock.t_s or 0) / 3600:.3f} simulated h in {(time.monotonic() - wall0) / 60:.1f} min wall, "
          f"{len(flights)} circle missions, {len(failed)} failed; samples in {args.csv}\n{text}")
    print(f"soak: {'PASS' if ok and not failed else 'FAIL'}: every process within {args.tolerance_mb:g} MB "
          f"of its RSS after the first simulated minute{'' if ok else ' NOT met'}")
    return 0 if ok and not failed else 1


if __name__ == "__main__":
    sys.exit(main())
