"""How a stack is laid out: its ports per instance, and where the lockstep processes run (a
core each, polling, for the link demo and benchmark; one shared core per vehicle for the whole
stack; nothing pinned in real time)."""
from __future__ import annotations

import argparse
import math

from autopilot.main import build_parser as autopilot_parser
from gcs_tools.gcs_cli import build_parser as gcs_parser
from gcs_tools.orchestrator.children import FlyCommand, RecordCommand
from gcs_tools.orchestrator.inprocess import RunConfig
from gcs_tools.orchestrator.over_link import link_commands
from gcs_tools.orchestrator.sim_hil import HilConfig, autopilot_command, sitl_command
from gcs_tools.orchestrator.stack import (
    LockstepPlacement,
    StackConfig,
    lockstep_placement,
    shared_lockstep_core,
    specs,
    zenoh_options,
)
from gcs_tools.orchestrator.through_stack import mission_args
from octo_core.ports import StackPorts
from sitl.server import build_parser as sitl_parser


def test_two_cores_give_a_core_each_and_polling_one_core_shares_and_sleeps() -> None:
    both = lockstep_placement({3, 1})
    assert (both.sitl_cpu, both.autopilot_cpu) == (1, 3) and both.spin_us > 0
    one = lockstep_placement({2})
    assert (one.sitl_cpu, one.autopilot_cpu, one.spin_us) == (2, 2, 0.0)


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


def test_the_stack_runs_on_the_instances_ports() -> None:
    """As PX4 SITL: one QGroundControl on 14550 sees every vehicle; the other ports are the instance's."""
    for n in (3, 37):
        p = StackPorts.for_instance(n)
        sitl, autopilot, bridge = (s.argv for s in specs(StackConfig(ports=p, instance=n)))
        assert sitl[sitl.index("--listen") + 1] == f"tcpin:127.0.0.1:{p.sim}"
        gcs = [autopilot[i + 1] for i, a in enumerate(autopilot) if a == "--gcs"]
        assert gcs == [f"udp:127.0.0.1:{p.gcs_bind}:127.0.0.1:14550:10",
                       f"udp:127.0.0.1:{p.api_bind}:127.0.0.1:{p.api_remote}:50",
                       f"udp:127.0.0.1:{p.bridge_bind}:127.0.0.1:{p.bridge_remote}:50"]
        assert (autopilot[autopilot.index("--sim") + 1], autopilot[autopilot.index("--instance") + 1]) == \
            (f"tcp:127.0.0.1:{p.sim}", str(n))
        assert bridge[bridge.index("--connect") + 1] == f"udpin:127.0.0.1:{p.bridge_remote}"
        assert bridge[bridge.index("--zenoh-listen") + 1] == f"tcp/127.0.0.1:{p.zenoh}"
        assert bridge[bridge.index("--sysid") + 1] == str(n + 1)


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


def parsed(argv: list[str]) -> argparse.Namespace:
    """The argv of one of our programs (`python -m MODULE ...`), parsed by that program's parser."""
    module, args = argv[2], argv[3:]
    return {"sitl.server": sitl_parser, "autopilot.main": autopilot_parser, "gcs_tools.gcs_cli": gcs_parser}[
        module]().parse_args(args)


def test_every_command_line_the_orchestrator_builds_is_one_its_program_takes(tmp_path) -> None:
    """One builder per program (gcs_tools.orchestrator.children), used by up, the demos and the
    rehearsal: whatever they start parses, and the options they set arrive."""
    cfg = StackConfig(ports=StackPorts.for_instance(5), instance=5, mass_scale=1.3, epsilon=0.01, adapt=False,
                      zenoh_connect=["tcp/10.0.0.1:7447"], zenoh_multicast=False, cpu=1)
    sitl, autopilot, bridge = (parsed(s.argv) for s in specs(cfg))
    assert (sitl.mass_scale, sitl.speed, sitl.cpu, autopilot.epsilon, autopilot.adapt, autopilot.instance) == \
        (1.3, 1.0, 1, 0.01, False, 5)
    assert (bridge.zenoh_connect, bridge.zenoh_multicast, bridge.sysid) == (["tcp/10.0.0.1:7447"], False, 6)

    run = RunConfig(case="step", duration=3.0, plant_rate_hz=2000.0, control_rate_hz=250.0, seed=4)
    plant, pilot = (parsed(c.argv()) for c in link_commands(run, 4999, tmp_path, False, LockstepPlacement(0, 1, 300)))
    assert (plant.rate, plant.sensor_rate, plant.seed, plant.cpu, plant.spin_us, plant.listen) == \
        (2000.0, 250.0, 4, 0, 300.0, "tcpin:127.0.0.1:4999")
    assert (pilot.demo, pilot.duration, pilot.rate, pilot.cpu, pilot.spin_us, pilot.realtime) == \
        ("step", 3.0, 250.0, 1, 300.0, False)
    plant, pilot = (parsed(c.argv()) for c in link_commands(run, 4999, tmp_path, True, LockstepPlacement(0, 1, 300)))
    assert (plant.cpu, plant.spin_us, plant.realtime, pilot.cpu, pilot.realtime) == (None, 0.0, True, None, True)

    hil = HilConfig(case="circle", duration=6.0, max_lag_ms=5.0, esc_rate_hz=10.0, gps_rate_hz=5.0, epsilon=0.05)
    plant = parsed(sitl_command(hil, "serial:/dev/pts/9:921600", 250.0).argv())
    pilot = parsed(autopilot_command(hil, "serial:/dev/pts/8:921600", str(tmp_path / "ts.csv")).argv())
    assert (plant.realtime, plant.sensor_rate, plant.max_lag_ms, plant.esc_rate, plant.gps_rate) == \
        (True, 250.0, 5.0, 10.0, 5.0)
    assert (pilot.realtime, pilot.demo, pilot.duration, pilot.gains, pilot.epsilon) == \
        (True, "circle", 6.0, "hil", 0.05)

    ride = RunConfig(case="circle", duration=25.0)
    fly = parsed(FlyCommand(mission=mission_args(ride), connect="udpin:127.0.0.1:5000", timeout_s=620.0).argv())
    record = parsed(RecordCommand(out=str(tmp_path), case="circle", profile="ideal", duration_s=25.0,
                                  timeout_s=620.0, zenoh=zenoh_options(cfg)).argv())
    assert (fly.mission, fly.turns, fly.timeout) == ("circle", 2.5, 620.0)
    assert (record.duration, record.zenoh_connect) == (25.0, [f"tcp/127.0.0.1:{cfg.ports.zenoh}", "tcp/10.0.0.1:7447"])
