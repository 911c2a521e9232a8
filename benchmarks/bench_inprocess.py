"""Speed of the flight core against its targets (a benchmark, not a test).

1. The in-process Case 2 circle (40 s simulated) flown `--runs` times: real-time factor =
   simulated seconds / wall seconds of the flight loop (RunResult.wall_seconds; setup and
   JIT compilation excluded: one short warm-up flight runs first). Target: >= 50x. Then the
   same in the harsh world of the `windy-moderate` scenario (8 m/s wind, moderate Dryden
   turbulence, the drag model; docs/DESIGN.md §10). Target: >= 150x.
2. One ABSMC step, `AbsmcController.update(state, ref)`: median and p99 over `--calls`
   calls after a warm-up, states and references along the circle. Target: <= 50 us median.
   Then the same step with the rotor-fault detection after it, as the link runner runs it
   (autopilot.vehicle.rotor_faults, an ESC report every 10th tick). Target: <= 30 us median.
3. The same circle over the simulator link in lockstep (`octo-sitl` + `octo-autopilot` as two
   processes, plant 1 kHz, control 500 Hz), `--link-runs` times, placed as `octo-sim demo`
   places them (`gcs_tools.orchestrator.stack.lockstep_placement`: a core each, polling for the peer's
   message, on a machine with two or more), then once more on one shared core for comparison.
   Target: >= 10x real time. `--link-runs 0` skips it.

Run: python benchmarks/bench_inprocess.py [--json FILE]
"""
from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from autopilot.control.absmc import AbsmcController
from autopilot.control.references import CircleReference
from autopilot.vehicle.rotor_faults import RotorFaultDetection
from gcs_tools.orchestrator.inprocess import RunConfig, run_in_process
from octo_core.airframe import load_airframe
from octo_core.state import VehicleState

TARGET_RTF = 50.0
TARGET_HARSH_RTF = 150.0
HARSH_SCENARIO = "windy-moderate"
TARGET_STEP_US = 50.0
TARGET_STEP_FDI_US = 30.0  # issue 11: the step with observer and fault detection
TARGET_LINK_RTF = 10.0


def bench_link(runs: int) -> dict[str, Any]:
    """Fly the circle over the lockstep link `runs` times as the demo places the processes, then
    once on one shared core; real-time factor of each flight."""
    import tempfile

    from gcs_tools.orchestrator.over_link import run_over_link
    from gcs_tools.orchestrator.stack import LockstepPlacement, lockstep_placement

    def fly(placement: LockstepPlacement) -> dict[str, Any]:
        with tempfile.TemporaryDirectory() as tmp:
            res = run_over_link(RunConfig(case="circle"), Path(tmp), placement=placement)
        return {"sim_s": res.sim_seconds, "wall_s": res.wall_seconds,
                "real_time_factor": res.sim_seconds / res.wall_seconds}

    placement = lockstep_placement()
    results = [fly(placement) for _ in range(runs)]
    cpu = min(os.sched_getaffinity(0))
    shared = fly(LockstepPlacement(cpu, cpu, 0.0))
    rtfs = [r["real_time_factor"] for r in results]
    return {"placement": placement.__dict__, "runs": results, "median_rtf": statistics.median(rtfs),
            "best_rtf": max(rtfs), "target_rtf": TARGET_LINK_RTF, "shared_core": shared}


def bench_inprocess(runs: int, scenario: str | None = None, target: float = TARGET_RTF) -> dict[str, Any]:
    """Fly the circle `runs` times (in `scenario`); real-time factor of each flight loop."""
    run_in_process(RunConfig(case="circle", duration=1.0, scenario=scenario))  # warm-up: JIT compile or cache load
    results = []
    for _ in range(runs):
        start = time.perf_counter()
        res = run_in_process(RunConfig(case="circle", scenario=scenario))
        total = time.perf_counter() - start
        results.append({"sim_s": res.sim_seconds, "loop_wall_s": res.wall_seconds, "total_wall_s": total,
                        "real_time_factor": res.sim_seconds / res.wall_seconds})
    rtfs = [r["real_time_factor"] for r in results]
    median = statistics.median(rtfs)
    return {"scenario": scenario, "runs": results, "median_rtf": median, "best_rtf": max(rtfs),
            "target_rtf": target, "median_over_target": median / target}


def circle_inputs(n: int, rate_hz: float) -> tuple[list[VehicleState], list[Any]]:
    """States a few mm off the circle reference, and the references, at the control rate."""
    traj = CircleReference()
    states, refs = [], []
    for k in range(n):
        t = k / rate_hz
        ref = traj.at(t)
        offset = 2e-3 * np.array([math.sin(3.1 * t), math.cos(2.3 * t), 0.5 * math.sin(1.7 * t)])
        states.append(VehicleState(t=t, position_ned=ref.position + offset, velocity_ned=ref.velocity.copy(),
                                   rotor_speeds=np.full(8, 350.0)))
        refs.append(ref)
    return states, refs


def bench_controller_step(calls: int, warmup: int, rate_hz: float = 500.0) -> dict[str, Any]:
    """Per-call time of AbsmcController.update in microseconds."""
    ctl = AbsmcController(load_airframe(), rate_hz=rate_hz)
    states, refs = circle_inputs(warmup + calls, rate_hz)
    for k in range(warmup):
        ctl.update(states[k], refs[k])
    times = np.empty(calls)
    clock = time.perf_counter_ns
    for i in range(calls):
        k = warmup + i
        t0 = clock()
        ctl.update(states[k], refs[k])
        times[i] = clock() - t0
    us = times / 1e3
    median = float(np.median(us))
    return {"calls": calls, "warmup_calls": warmup, "median_us": median, "p99_us": float(np.percentile(us, 99)),
            "mean_us": float(np.mean(us)), "target_median_us": TARGET_STEP_US,
            "target_over_median": TARGET_STEP_US / median}


def bench_step_with_detection(calls: int, warmup: int, rate_hz: float = 500.0) -> dict[str, Any]:
    """Per-tick time of the ABSMC step (observer on) plus the rotor-fault detection as the link
    runner runs it (autopilot.vehicle.rotor_faults: the ESC monitor every tick with a report
    every 10th, the propeller monitor every 10 ms), in microseconds."""
    airframe = load_airframe()
    ctl = AbsmcController(airframe, rate_hz=rate_hz)
    faults = RotorFaultDetection(ctl)
    states, refs = circle_inputs(warmup + calls, rate_hz)
    motor = ctl.layout["motor"]
    speeds = [None] * (warmup + calls)
    times = np.empty(calls)
    clock = time.perf_counter_ns
    for k in range(warmup + calls):
        t0 = clock()
        ctl.update(states[k], refs[k])
        u = ctl.out[motor]
        faults.after_tick(k / rate_hz, u, speeds[k - 1] if k % 10 == 0 and k else None)
        if k >= warmup:
            times[k - warmup] = clock() - t0
        speeds[k] = airframe.speed_from_motor_command(u)  # what the ESCs report (outside the timing)
    us = times / 1e3
    median = float(np.median(us))
    return {"calls": calls, "median_us": median, "p99_us": float(np.percentile(us, 99)),
            "mean_us": float(np.mean(us)), "target_median_us": TARGET_STEP_FDI_US}


def circle_table(inproc: dict[str, Any]) -> list[str]:
    """One in-process series of flights as table lines."""
    world = f"scenario {inproc['scenario']}" if inproc["scenario"] else "calm"
    lines = [f"in-process circle, 40 s simulated, {world} (real-time factor = sim s / flight-loop wall s)",
             f"{'run':>5} {'loop wall (s)':>14} {'total wall (s)':>15} {'real-time factor':>17}"]
    for i, r in enumerate(inproc["runs"], start=1):
        lines.append(f"{i:>5} {r['loop_wall_s']:>14.3f} {r['total_wall_s']:>15.3f} {r['real_time_factor']:>16.1f}x")
    lines.append(f"median {inproc['median_rtf']:.1f}x, best {inproc['best_rtf']:.1f}x; target >= "
                 f"{inproc['target_rtf']:g}x: median is {inproc['median_over_target']:.2f} x the target")
    return lines


def table(inproc: dict[str, Any], harsh: dict[str, Any], step: dict[str, Any], fdi: dict[str, Any],
          link: dict[str, Any] | None) -> str:
    """The figures as a small plain-text table."""
    lines = [*circle_table(inproc), "", *circle_table(harsh)]
    lines += [
        f"harsh/calm cost ratio {inproc['median_rtf'] / harsh['median_rtf']:.2f}",
        "",
        f"ABSMC step, AbsmcController.update, {step['calls']} calls after {step['warmup_calls']} warm-up",
        f"median {step['median_us']:.1f} us, p99 {step['p99_us']:.1f} us, mean {step['mean_us']:.1f} us; "
        f"target <= {TARGET_STEP_US:g} us median: {step['target_over_median']:.2f} x faster than the target",
        "",
        "ABSMC step plus rotor-fault detection (ESC monitor, propeller monitor), per tick",
        f"median {fdi['median_us']:.1f} us, p99 {fdi['p99_us']:.1f} us, mean {fdi['mean_us']:.1f} us; "
        f"target <= {TARGET_STEP_FDI_US:g} us median: {TARGET_STEP_FDI_US / fdi['median_us']:.2f} x faster",
    ]
    if link is not None:
        p = link["placement"]
        lines += ["", "circle over the lockstep simulator link, two processes (wall s of the autopilot's flight loop)",
                  f"placement: octo-sitl on CPU {p['sitl_cpu']}, octo-autopilot on CPU {p['autopilot_cpu']}, "
                  f"polling {p['spin_us']:g} us before sleeping"]
        for i, r in enumerate(link["runs"], start=1):
            lines.append(f"{i:>5} {r['wall_s']:>14.3f} {'':>15} {r['real_time_factor']:>16.1f}x")
        lines.append(f"median {link['median_rtf']:.1f}x, best {link['best_rtf']:.1f}x; target >= "
                     f"{TARGET_LINK_RTF:g}x: median is {link['median_rtf'] / TARGET_LINK_RTF:.2f} x the target; "
                     f"in-process/link ratio {inproc['median_rtf'] / link['median_rtf']:.0f}")
        sh = link["shared_core"]
        lines.append(f"for comparison, both on one core, sleeping: {sh['wall_s']:.3f} s, {sh['real_time_factor']:.1f}x")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3, help="circle flights (default: %(default)s)")
    parser.add_argument("--calls", type=int, default=20000, help="timed controller calls (default: %(default)s)")
    parser.add_argument("--warmup", type=int, default=2000,
                        help="untimed controller calls first (default: %(default)s)")
    parser.add_argument("--link-runs", type=int, default=2,
                        help="circle flights over the lockstep link (default: %(default)s; 0 skips)")
    parser.add_argument("--json", metavar="FILE", type=Path, default=None, help="also write the figures as JSON")
    args = parser.parse_args(argv)
    inproc = bench_inprocess(args.runs)
    harsh = bench_inprocess(args.runs, HARSH_SCENARIO, TARGET_HARSH_RTF)
    step = bench_controller_step(args.calls, args.warmup)
    fdi = bench_step_with_detection(args.calls, args.warmup)
    link = bench_link(args.link_runs) if args.link_runs > 0 else None
    print(table(inproc, harsh, step, fdi, link))
    if args.json is not None:
        machine = {"python": sys.version.split()[0], "platform": platform.platform(),
                   "processor": platform.processor() or platform.machine(), "numpy": np.__version__}
        args.json.write_text(json.dumps({"inprocess_circle": inproc, "inprocess_circle_harsh": harsh,
                                         "controller_step": step, "step_with_detection": fdi,
                                         "link_circle": link,
                                         "machine": machine}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
