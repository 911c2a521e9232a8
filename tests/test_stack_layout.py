"""How a stack is laid out: its ports per instance, and where the lockstep processes run (a
core each, polling, for the link demo and benchmark; one shared core per vehicle for the whole
stack; nothing pinned in real time)."""
from __future__ import annotations

import math

from gcs_tools.orchestrator.stack import StackConfig, StackPorts, lockstep_placement, shared_lockstep_core, specs


def test_two_cores_give_a_core_each_and_polling_one_core_shares_and_sleeps() -> None:
    both = lockstep_placement({3, 1})
    assert (both.sitl_cpu, both.autopilot_cpu) == (1, 3) and both.spin_us > 0
    assert both.sitl_args() == ["--cpu", "1", "--spin-us", repr(both.spin_us)]
    one = lockstep_placement({2})
    assert (one.sitl_cpu, one.autopilot_cpu, one.spin_us) == (2, 2, 0.0)
    assert one.autopilot_args() == ["--cpu", "2"]


def test_whole_stack_instances_spread_over_the_allowed_cores() -> None:
    assert [shared_lockstep_core(n, {0, 5, 7}) for n in range(4)] == [0, 5, 7, 0]
    assert shared_lockstep_core(0, set()) is None


def cpu_of(argv: list[str]) -> str | None:
    return argv[argv.index("--cpu") + 1] if "--cpu" in argv else None


def test_the_stack_pins_plant_and_autopilot_in_lockstep_only() -> None:
    lockstep = StackConfig(ports=StackPorts.for_instance(1), instance=1, cpu=1)
    sitl, autopilot, bridge = specs(lockstep)
    assert (cpu_of(sitl.argv), cpu_of(autopilot.argv), cpu_of(bridge.argv)) == ("1", "1", None)
    realtime = StackConfig(ports=StackPorts.for_instance(1), instance=1, cpu=1, realtime=True)
    assert all(cpu_of(s.argv) is None for s in specs(realtime))


def test_every_instance_sends_to_the_ground_stations_14550_and_offsets_the_rest() -> None:
    """As PX4 SITL: one QGroundControl on 14550 sees every vehicle; the API ports are per instance."""
    p0, p3 = StackPorts.for_instance(0), StackPorts.for_instance(3)
    assert p0.gcs_remote == p3.gcs_remote == 14550
    assert (p3.sim, p3.gcs_bind, p3.api_bind, p3.api_remote) == (4563, 18573, 14583, 14543)
    autopilot = specs(StackConfig(ports=p3, instance=3))[1].argv
    assert "udp:127.0.0.1:18573:127.0.0.1:14550:10" in autopilot


def speed_of(argv: list[str]) -> str:
    return argv[argv.index("--speed") + 1]


def test_up_runs_lockstep_at_real_time_unless_told_and_the_demo_as_fast_as_it_can() -> None:
    """As PX4_SIM_SPEED_FACTOR: `octo-sim up` paces lockstep at 1x by default; `--speed max` and the
    demo (StackConfig speed inf) leave it unpaced; the plant alone gets the speed in lockstep."""
    ports = StackPorts.for_instance(0)
    assert speed_of(specs(StackConfig(ports=ports))[0].argv) == "1.0"
    assert speed_of(specs(StackConfig(ports=ports, speed=math.inf))[0].argv) == "max"
    assert "--speed" not in specs(StackConfig(ports=ports))[1].argv
    realtime = specs(StackConfig(ports=ports, realtime=True, speed=2.0))
    assert speed_of(realtime[0].argv) == speed_of(realtime[1].argv) == "2.0"
