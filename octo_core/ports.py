"""The ports of vehicle instance N's stack, all on one host: one scheme for every program.

Instances 0..9 have PX4 SITL's ports, as PX4 users expect them: the simulator link on TCP
4560 + N, the ground stations' endpoint binding 18570 + N and sending to 14550 (every
instance sends there, so one QGroundControl sees every vehicle; the system ids tell them
apart), the APIs' endpoint binding 14580 + N and sending to 14540 + N. The zenoh bridge's
endpoint binds 14590 + N and sends to 14560 + N, and the bridge listens for zenoh on TCP
7447 + N.

PX4's "+ N" runs those four 145xx ports into one another from instance 10 on (instance 10's
API port would be the ground stations' 14550, instance 40's the API bind of instance 0, the
bridge's 14560 + 20 the API bind 14580), so instances 10..MAX_INSTANCE take those four from
blocks of their own, each 1000 wide: API remote 24000 + N, API bind 25000 + N, bridge remote
26000 + N, bridge bind 27000 + N. The simulator, ground-station bind and zenoh ports keep
"+ N", whose ranges cannot meet. Every port of every allowed instance is then distinct from
every other, but the ground stations' 14550, shared on purpose; all lie below Linux's
ephemeral range (32768 up), so the OS never hands one out to a client socket.
"""
from __future__ import annotations

import socket
from dataclasses import dataclass, fields

MAX_INSTANCE = 200  # --instance N: system id 1 + N (MAVLink's ids stop at 255)
PX4_INSTANCES = 10  # instances 0..9 use PX4 SITL's own ports

SIM_PORT = 4560  # TCP: octo-sitl listens, octo-autopilot connects (PX4's simulator port)
GCS_BIND_PORT, GCS_REMOTE_PORT = 18570, 14550  # the ground stations' endpoint (QGroundControl, MAVProxy)
API_BIND_PORT, API_REMOTE_PORT = 14580, 14540  # the APIs' endpoint (MAVSDK, octo-gcs scripts)
BRIDGE_BIND_PORT, BRIDGE_REMOTE_PORT = 14590, 14560  # the zenoh bridge's endpoint (octo-gcs bridge)
ZENOH_PORT = 7447  # TCP: the bridge's zenoh listener (zenoh's own default port)
# Instances PX4_INSTANCES..MAX_INSTANCE: the bases of the blocks that replace the 145xx ports.
HIGH_API_REMOTE, HIGH_API_BIND, HIGH_BRIDGE_REMOTE, HIGH_BRIDGE_BIND = 24000, 25000, 26000, 27000


def check_instance(n: int) -> None:
    """ValueError unless `n` is an instance the scheme has ports for."""
    if not 0 <= n <= MAX_INSTANCE:
        raise ValueError(f"instance must be in 0..{MAX_INSTANCE}, got {n}")


@dataclass(frozen=True)
class StackPorts:
    """Every port of one stack (all on 127.0.0.1 for a local stack)."""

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
        """Instance N's ports (the module's docstring gives the scheme)."""
        check_instance(n)
        if n < PX4_INSTANCES:
            api_remote, api_bind = API_REMOTE_PORT + n, API_BIND_PORT + n
            bridge_remote, bridge_bind = BRIDGE_REMOTE_PORT + n, BRIDGE_BIND_PORT + n
        else:
            api_remote, api_bind = HIGH_API_REMOTE + n, HIGH_API_BIND + n
            bridge_remote, bridge_bind = HIGH_BRIDGE_REMOTE + n, HIGH_BRIDGE_BIND + n
        return cls(sim=SIM_PORT + n, gcs_bind=GCS_BIND_PORT + n, gcs_remote=GCS_REMOTE_PORT,
                   api_bind=api_bind, api_remote=api_remote, bridge_bind=bridge_bind,
                   bridge_remote=bridge_remote, zenoh=ZENOH_PORT + n)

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
        """The ports a stack listens on over TCP: the simulator link and zenoh."""
        return (self.sim, self.zenoh)

    def udp_ports(self) -> tuple[int, ...]:
        """The UDP ports a stack binds: the autopilot's three endpoints and the bridge's."""
        return (self.gcs_bind, self.api_bind, self.bridge_bind, self.bridge_remote)


def instance_port(port: int, instance: int) -> int:
    """The port instance N uses where instance 0 uses `port`: the same role's port of the
    scheme (the ground stations' 14550 stays), or `port` + N for a port outside the scheme
    (PX4's rule)."""
    check_instance(instance)
    base, mine = StackPorts.for_instance(0), StackPorts.for_instance(instance)
    for role in fields(StackPorts):
        if getattr(base, role.name) == port:
            return int(getattr(mine, role.name))
    return port + instance
