"""The processes of one vehicle's stack and the ports that join them.

One place decides the command lines of `octo-sitl`, `octo-autopilot` and the zenoh bridge
(`octo-gcs bridge`) and the ports between them, for `octo-sim up` (PX4-style ports offset
by the instance number) and for `octo-sim demo` (ports the OS picks free, so a demo never
clashes with a stack that is already up).

    octo-sitl  tcpin:127.0.0.1:4560+N  ◀── simulator link ──▶  octo-autopilot
    octo-autopilot  udp 18570+N → 14550    ground stations (QGroundControl, MAVProxy; all instances)
                    udp 14580+N → 14540+N  APIs (MAVSDK, octo-gcs scripts)
                    udp 14590+N → 14560+N  the zenoh bridge (octo-gcs bridge)
    octo-gcs bridge  zenoh peer, listening on tcp/127.0.0.1:7447+N (plus any --zenoh-connect)
"""
from __future__ import annotations

import os
import socket
import sys
from dataclasses import dataclass, field

from gcs_tools.orchestrator.launcher import ChildSpec
from sitl.pacing import format_speed

SIM_PORT, GCS_BIND, GCS_REMOTE, API_BIND, API_REMOTE = 4560, 18570, 14550, 14580, 14540
BRIDGE_BIND, BRIDGE_REMOTE, ZENOH_PORT = 14590, 14560, 7447
GCS_RATE_HZ, API_RATE_HZ, BRIDGE_RATE_HZ = 10, 50, 50
STATUS_INTERVAL_S = 30.0  # octo-sitl's short status line (and at once when a problem counter moves)


@dataclass(frozen=True)
class StackPorts:
    """Every port of one stack (all on 127.0.0.1)."""

    sim: int
    gcs_bind: int
    gcs_remote: int
    api_bind: int
    api_remote: int
    bridge_bind: int
    bridge_remote: int
    zenoh: int

    @classmethod
    def for_instance(cls, n: int) -> StackPorts:
        """PX4 SITL's ports plus the bridge's, each offset by the instance number but the ground
        stations' 14550, which every instance sends to (as PX4's do)."""
        return cls(SIM_PORT + n, GCS_BIND + n, GCS_REMOTE, API_BIND + n, API_REMOTE + n,
                   BRIDGE_BIND + n, BRIDGE_REMOTE + n, ZENOH_PORT + n)

    @classmethod
    def free(cls) -> StackPorts:
        """Ports nothing uses now (TCP for sim and zenoh, UDP for the rest), picked by the OS."""
        socks = []
        try:
            def pick(kind: int) -> int:
                s = socket.socket(socket.AF_INET, kind)
                s.bind(("127.0.0.1", 0))
                socks.append(s)
                return s.getsockname()[1]
            tcp, udp = socket.SOCK_STREAM, socket.SOCK_DGRAM
            return cls(pick(tcp), pick(udp), pick(udp), pick(udp), pick(udp), pick(udp), pick(udp), pick(tcp))
        finally:
            for s in socks:
                s.close()

    def tcp_ports(self) -> tuple[int, ...]:
        return (self.sim, self.zenoh)

    def udp_ports(self) -> tuple[int, ...]:
        return (self.gcs_bind, self.api_bind, self.bridge_bind, self.bridge_remote)


@dataclass(frozen=True)
class LockstepPlacement:
    """Where the two lockstep processes run and how they wait for each other's message.

    The exchange alternates (the plant waits for the answer, the autopilot for the state), so
    what costs is waking up: a loopback TCP round trip between two processes sleeping in
    select() on separate cores takes ~90 us on these VMs, against ~8 us when they share one
    core or the waiting one polls (measured with a bare ping-pong). Polling on a core each
    also lets each process do its bookkeeping while the other computes.
    """

    sitl_cpu: int | None
    autopilot_cpu: int | None
    spin_us: float  # poll this long for the peer's message before sleeping (0: sleep at once)

    def args(self, cpu: int | None) -> list[str]:
        return [*(["--cpu", str(cpu)] if cpu is not None else []),
                *(["--spin-us", repr(self.spin_us)] if self.spin_us > 0 else [])]

    def sitl_args(self) -> list[str]:
        return self.args(self.sitl_cpu)

    def autopilot_args(self) -> list[str]:
        return self.args(self.autopilot_cpu)


LOCKSTEP_SPIN_US = 300.0  # longer than the peer's compute per exchange (~60 us), short of a stall


def lockstep_placement(cpus: set[int] | None = None) -> LockstepPlacement:
    """A core each, polling, when there are two (measured: 14.5-16x real time for the circle
    against 9x on one shared core); otherwise one shared core, sleeping."""
    allowed = sorted(os.sched_getaffinity(0) if cpus is None else cpus)
    if len(allowed) >= 2:
        return LockstepPlacement(allowed[0], allowed[1], LOCKSTEP_SPIN_US)
    return LockstepPlacement(allowed[0] if allowed else None, allowed[0] if allowed else None, 0.0)


def shared_lockstep_core(instance: int = 0, cpus: set[int] | None = None) -> int | None:
    """The core a whole stack's octo-sitl and octo-autopilot share in lockstep: instance N on
    the N-th allowed core (wrapping), so several vehicles spread over the machine. Sharing a
    core makes their exchange cheap (measured: the demo at 3.0-3.9x real time against 2.6x
    unpinned) and leaves the other cores to the bridge and the ground station."""
    allowed = sorted(os.sched_getaffinity(0) if cpus is None else cpus)
    return allowed[instance % len(allowed)] if allowed else None


@dataclass
class StackConfig:
    """What runs: the plant's and the controller's options, the mode and the ports."""

    ports: StackPorts
    instance: int = 0
    airframe: str | None = None
    profile: str = "ideal"
    seed: int = 0
    mass_scale: float = 1.0
    gains: str = "default"
    adapt: bool = True
    epsilon: float | None = None
    realtime: bool = False
    speed: float = 1.0  # simulated s per wall s (math.inf: lockstep as fast as it goes)
    bridge: bool = True
    zenoh_connect: list[str] = field(default_factory=list)
    zenoh_multicast: bool = True
    autopilot_log: str | None = None
    plant_log: str | None = None
    cpu: int | None = None  # lockstep: octo-sitl and octo-autopilot on this CPU, sleeping (the other
                            # CPUs stay for the bridge and the scripts: polling would starve them)

    @property
    def sysid(self) -> int:
        return 1 + self.instance


def _module(name: str) -> list[str]:
    return [sys.executable, "-m", name]


def sitl_spec(cfg: StackConfig) -> ChildSpec:
    argv = [*_module("sitl.server"), "--listen", f"tcpin:127.0.0.1:{cfg.ports.sim}", "--profile", cfg.profile,
            "--seed", str(cfg.seed), "--mass-scale", repr(cfg.mass_scale),
            "--status-interval", repr(STATUS_INTERVAL_S), "--speed", format_speed(cfg.speed)]
    argv += ["--airframe", cfg.airframe] if cfg.airframe else []
    argv += ["--realtime"] if cfg.realtime else []
    argv += ["--log", cfg.plant_log] if cfg.plant_log else []
    argv += ["--cpu", str(cfg.cpu)] if cfg.cpu is not None and not cfg.realtime else []
    return ChildSpec("octo-sitl", argv, ready_tcp_port=cfg.ports.sim)


def autopilot_spec(cfg: StackConfig) -> ChildSpec:
    p = cfg.ports
    argv = [*_module("autopilot.main"), "--sim", f"tcp:127.0.0.1:{p.sim}", "--instance", str(cfg.instance),
            "--gains", cfg.gains, "--connect-timeout", "30",
            "--gcs", f"udp:127.0.0.1:{p.gcs_bind}:127.0.0.1:{p.gcs_remote}:{GCS_RATE_HZ}",
            "--gcs", f"udp:127.0.0.1:{p.api_bind}:127.0.0.1:{p.api_remote}:{API_RATE_HZ}"]
    if cfg.bridge:
        argv += ["--gcs", f"udp:127.0.0.1:{p.bridge_bind}:127.0.0.1:{p.bridge_remote}:{BRIDGE_RATE_HZ}"]
    argv += ["--airframe", cfg.airframe] if cfg.airframe else []
    argv += [] if cfg.adapt else ["--no-adapt"]
    argv += ["--epsilon", repr(cfg.epsilon)] if cfg.epsilon is not None else []
    argv += ["--realtime", "--speed", repr(cfg.speed)] if cfg.realtime else []
    argv += ["--log", cfg.autopilot_log] if cfg.autopilot_log else []
    argv += ["--cpu", str(cfg.cpu)] if cfg.cpu is not None and not cfg.realtime else []
    return ChildSpec("octo-autopilot", argv)


def zenoh_options(cfg: StackConfig) -> list[str]:
    """How a zenoh participant of this stack meets the bridge (and the router, if any)."""
    out = ["--zenoh-connect", f"tcp/127.0.0.1:{cfg.ports.zenoh}"]
    for endpoint in cfg.zenoh_connect:
        out += ["--zenoh-connect", endpoint]
    return out + ([] if cfg.zenoh_multicast else ["--no-zenoh-multicast"])


def bridge_spec(cfg: StackConfig) -> ChildSpec:
    argv = [*_module("gcs_tools.gcs_cli"), "bridge", "--connect", f"udpin:127.0.0.1:{cfg.ports.bridge_remote}",
            "--sysid", str(cfg.sysid), "--zenoh-listen", f"tcp/127.0.0.1:{cfg.ports.zenoh}"]
    for endpoint in cfg.zenoh_connect:
        argv += ["--zenoh-connect", endpoint]
    argv += [] if cfg.zenoh_multicast else ["--no-zenoh-multicast"]
    return ChildSpec("octo-gcs bridge", argv)


def specs(cfg: StackConfig) -> list[ChildSpec]:
    """The children in start order."""
    out = [sitl_spec(cfg), autopilot_spec(cfg)]
    if cfg.bridge:
        out.append(bridge_spec(cfg))
    return out


def connect_help(cfg: StackConfig) -> str:
    """Where to point ground stations, APIs and zenoh subscribers."""
    p, n = cfg.ports, cfg.sysid
    lines = [
        f"  QGroundControl   listens on UDP {p.gcs_remote} by default: it connects by itself"
        + ("" if p.gcs_remote == GCS_REMOTE else f" (set a UDP link on port {p.gcs_remote})"),
        f"  MAVProxy         mavproxy.py --master=udpin:127.0.0.1:{p.gcs_remote}",
        f"  MAVSDK           System().connect(system_address=\"udpin://0.0.0.0:{p.api_remote}\")",
        f"  octo-gcs         octo-gcs fly circle --connect udpin:127.0.0.1:{p.api_remote}",
    ]
    if cfg.bridge:
        zo = " ".join(zenoh_options(cfg))
        lines += [
            f"  zenoh            octo/{n}/telemetry/<topic>, octo/{n}/status, octo/{n}/mission "
            f"(bridge listens on tcp/127.0.0.1:{p.zenoh})",
            f"  watch            octo-gcs watch {zo}",
        ]
    return "\n".join(lines)
