"""The propeller monitor (autopilot.vehicle.propeller_monitor) in flight (a benchmark, not a test).

In-process flights (the loop of tests/test_propeller_monitor.py's `fly`, the controller's
default gains with the observer on):
- latency: `efficiency 0` and `efficiency 0.5` injected at --fault-at s of the Case 2 circle
  on each of the 8 rotors, ideal and realistic profiles; the rotor flagged, the time from the
  plant's fault onset to the flag, and η̂ at the end (--after s past the onset);
- false alarms: --minutes of the circle in `windy-moderate` and `moderate-turbulence` with the
  realistic profile, and the ideal profile's Case 1 step and Case 2 circle and the 30 %
  payload (mass ×1.3, both profiles): the alarms, the largest per-tick test statistic and the
  largest one held for HOLD_S (the decision's), each against DELTA_ON;
- reconfiguration: rotor 3 at efficiency 0 and 0.5, the controller reallocated with η̂
  (`set_rotor_efficiency`, docs/DESIGN.md §11.4) 0.5 s after the onset: the rotor stays
  flagged, alone, and η̂ after 5 s;
- the cost of one `update` call (best of 5 passes of 10 000 calls).

    python benchmarks/propeller_monitor.py [--minutes 10] [--fault-at 15] [--after 0.6]
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from autopilot.vehicle.propeller_monitor import DELTA_ON, HOLD_S, PropellerMonitor  # noqa: E402
from octo_core.rates import CONTROL_RATE_HZ  # noqa: E402
from test_propeller_monitor import AIRFRAME, HOVER_N, B, Flight, N, estimate_of, fly  # noqa: E402


def held_statistic(flight: Flight) -> float:
    """The largest statistic held by one rotor for HOLD_S: the running minimum over each run of
    ticks with the same best rotor and a passing fit, taken once the run is HOLD_S long."""
    hold = int(round(HOLD_S * CONTROL_RATE_HZ))
    stat, best = flight.statistic, flight.best
    largest, run_start = 0.0, 0
    for k in range(len(stat)):
        if stat[k] <= 0.0 or (k > 0 and best[k] != best[k - 1]):
            run_start = k
        if stat[k] > 0.0 and k - run_start >= hold:
            largest = max(largest, float(stat[k - hold:k + 1].min()))
    return largest


def latency_table(fault_at: float, after: float) -> None:
    print(f"Isolation latency: Case 2 circle, fault at {fault_at:g} s, flags within {after:g} s "
          "(ms from the plant's onset; rotor flagged; η̂ at the end)")
    for efficiency in (0.0, 0.5):
        for profile in ("ideal", "realistic"):
            cells, worst = [], 0.0
            for rotor in range(1, N + 1):
                flight = fly("circle", profile, fault_at + after, fault=(fault_at, rotor, efficiency))
                flags = [(t, r) for t, r, kind in flight.events if kind]
                if not flags or flight.onset_s is None:
                    cells.append(f"{rotor}: none")
                    worst = float("inf")
                    continue
                t, flagged = flags[0]
                latency = (t - flight.onset_s) * 1e3
                worst = max(worst, latency if flagged == rotor else float("inf"))
                mark = "" if flagged == rotor and len(flags) == 1 else f" (flagged {[r for _, r in flags]})"
                cells.append(f"{rotor}: {latency:.0f}{mark} η̂ {flight.efficiency_estimate[rotor - 1]:.2f}")
            print(f"  efficiency {efficiency:g} {profile:9s} worst {worst:.0f} ms | " + " | ".join(cells))


def reconfigured(fault_at: float) -> None:
    print("Reallocated: rotor 3 faulty at the onset, set_rotor_efficiency(η̂) 0.5 s after it; 5 s after it:")
    for efficiency in (0.0, 0.5):
        for profile in ("ideal", "realistic"):
            flight = fly("circle", profile, fault_at + 5.0, fault=(fault_at, 3, efficiency),
                         reconfigure_at=fault_at + 0.5)
            print(f"  efficiency {efficiency:g} {profile:9s} changes {[(r, k) for _, r, k in flight.events]}, "
                  f"η̂ {np.round(flight.efficiency_estimate, 3).tolist()}")


def false_alarms(minutes: float) -> None:
    print(f"False alarms (threshold DELTA_ON = {DELTA_ON:g} on the weakest signature row's 1 − η̂, "
          f"held {HOLD_S * 1e3:.0f} ms)")
    flights = [("windy-moderate, realistic, circle", "circle", "realistic", 60 * minutes, "windy-moderate", 1.0),
               ("moderate-turbulence, realistic, circle", "circle", "realistic", 60 * minutes,
                "moderate-turbulence", 1.0),
               ("calm, ideal, Case 1 step", "step", "ideal", 20.0, None, 1.0),
               ("calm, ideal, Case 2 circle", "circle", "ideal", 40.0, None, 1.0),
               ("calm, realistic, Case 2 circle", "circle", "realistic", 40.0, None, 1.0),
               ("payload x1.3, ideal, circle", "circle", "ideal", 40.0, None, 1.3),
               ("payload x1.3, realistic, circle", "circle", "realistic", 40.0, None, 1.3)]
    for label, case, profile, seconds, scenario, mass in flights:
        start = time.perf_counter()
        flight = fly(case, profile, seconds, scenario=scenario, mass_scale=mass)
        held = held_statistic(flight)
        margin = f"margin x{DELTA_ON / held:.1f}" if held >= 1e-3 else "none held"
        print(f"  {label:40s} {seconds:5.0f} s: alarms {len(flight.events)}, largest statistic "
              f"{flight.statistic.max():.3f} (x{flight.statistic.max() / DELTA_ON:.2f} of the threshold), "
              f"held {held:.3f} ({margin})  [{time.perf_counter() - start:.0f} s wall]")


def cost() -> None:
    monitor = PropellerMonitor(AIRFRAME)
    rng = np.random.default_rng(1)
    quat = np.array([1.0, 0.0, 0.0, 0.0])
    x5 = np.full(N, HOVER_N)
    dhats = [estimate_of(0.05 * HOVER_N * rng.normal(size=4) * np.abs(B).max(axis=1)) for _ in range(64)]
    calls, best = 10_000, float("inf")
    for _ in range(5):
        monitor.reset()
        start = time.perf_counter()
        for k in range(calls):
            monitor.update(k * 0.002, dhats[k & 63], quat, x5, B, (), True)
        best = min(best, time.perf_counter() - start)
    print(f"Cost: {best / calls * 1e6:.1f} µs per update (8 rotors, no fault)")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=10.0, help="simulated minutes of each turbulent flight")
    parser.add_argument("--fault-at", type=float, default=15.0, help="fault onset in the circle, s")
    parser.add_argument("--after", type=float, default=0.6, help="seconds flown after the onset")
    args = parser.parse_args(argv)
    cost()
    latency_table(args.fault_at, args.after)
    reconfigured(args.fault_at)
    false_alarms(args.minutes)
    return 0


if __name__ == "__main__":
    sys.exit(main())
