"""`GcsLink`: the UDP endpoints of the GCS link and the dispatch of what arrives on them.

Endpoints as PX4 SITL has them: the autopilot binds 127.0.0.1:18570 and sends to :14550
(ground stations, control streams at 10 Hz), binds :14580 and sends to :14540 (APIs such as
MAVSDK, control streams at 50 Hz); `--instance N` takes instance N's ports (octo_core.ports):
every instance sends to the ground stations' 14550, so one QGroundControl sees every vehicle
(PX4 does the same; the system ids tell them apart). Each endpoint
sends to the default remote until someone talks to it, then to the source address of the
last packet received (so a client on any port is answered).

Threading: none. `poll()` never blocks (non-blocking sockets, a bounded amount of work:
at most MAX_DATAGRAMS_PER_POLL received and BURST queued messages sent per call; what one
poll sends to an endpoint is packed into as few datagrams as fit 1472 bytes), and the
fixed-rate loop calls it between control ticks, after the actuator answer has gone out.
Why not a thread: the GIL would let a link thread hold the control loop off for up to
the interpreter's switch interval (5 ms), ten times the real-time budget of 0.5 ms p99
period error, and every Commander change would need locking; between ticks, the Commander
changes only at tick boundaries, which also keeps lockstep flights reproducible.
"""
from __future__ import annotations

import socket
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from autopilot.gcs.commands import CommandHandler
from autopilot.gcs.mission_protocol import MissionProtocol
from autopilot.gcs.params import ParamProtocol, build_table
from autopilot.gcs.peer import Peer
from autopilot.gcs.telemetry import CONTROL_STREAMS, StreamScheduler, Telemetry, control_intervals
from autopilot.vehicle.commander import Commander
from autopilot.vehicle.feasibility import check_mission
from autopilot.vehicle.modes import base_mode, system_state
from octo_core.faults import FAILURE_INJECTION_PARAM
from octo_core.ports import StackPorts
from octo_core.protocol import HEARTBEAT_PERIOD_S
from octo_core.sim_link_messages import encode, new_codec
from octo_core.transport import report_dropped

GCS_RATE_HZ, API_RATE_HZ = 10.0, 50.0  # control streams of the ground stations' and the APIs' endpoints
MAX_DATAGRAMS_PER_POLL = 64
MAX_DATAGRAM = 1472  # bytes: one Ethernet MTU of UDP payload
BURST = 20
QUEUE_MAX = 1024  # messages queued per endpoint (18 parameter lists): beyond, the oldest go
_TARGETED = frozenset((  # messages with target_system and target_component, not commands
    "MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_REQUEST_LIST", "MISSION_REQUEST_INT",
    "MISSION_REQUEST", "MISSION_CLEAR_ALL", "MISSION_SET_CURRENT", "MISSION_ACK", "PARAM_REQUEST_LIST",
    "PARAM_REQUEST_READ", "PARAM_SET", "SET_POSITION_TARGET_LOCAL_NED"))


@dataclass(frozen=True)
class EndpointConfig:
    """One UDP endpoint: where it binds, where it sends until someone talks, its control-stream rate."""

    bind_host: str
    bind_port: int
    remote_host: str
    remote_port: int
    rate_hz: float = API_RATE_HZ

    def __str__(self) -> str:
        return f"udp:{self.bind_host}:{self.bind_port}:{self.remote_host}:{self.remote_port}:{self.rate_hz:g}"


def default_endpoints(instance: int = 0, host: str = "127.0.0.1") -> list[EndpointConfig]:
    """PX4 SITL's pair of the instance's ports (octo_core.ports): ground stations, then APIs."""
    p = StackPorts.for_instance(instance)
    return [EndpointConfig(host, p.gcs_bind, host, p.gcs_remote, GCS_RATE_HZ),
            EndpointConfig(host, p.api_bind, host, p.api_remote, API_RATE_HZ)]


def parse_endpoint(text: str) -> EndpointConfig:
    """`udp:BIND_HOST:BIND_PORT:REMOTE_HOST:REMOTE_PORT[:RATE_HZ]` (rate of the control streams, default 50)."""
    parts = text.strip().split(":")
    if parts[0] != "udp" or len(parts) not in (5, 6):
        raise ValueError(f"GCS endpoint must be udp:BIND_HOST:BIND_PORT:REMOTE_HOST:REMOTE_PORT[:RATE_HZ], "
                         f"got {text!r}")
    try:
        bind_port, remote_port = int(parts[2]), int(parts[4])
        rate = float(parts[5]) if len(parts) == 6 else API_RATE_HZ
    except ValueError as exc:
        raise ValueError(f"GCS endpoint ports must be integers and the rate a number, got {text!r}") from exc
    if not (0 <= bind_port < 65536 and 0 < remote_port < 65536):
        raise ValueError(f"GCS endpoint ports out of range in {text!r}")
    if not rate >= 0:
        raise ValueError(f"GCS endpoint rate must be >= 0 Hz, got {text!r}")
    return EndpointConfig(parts[1], bind_port, parts[3], remote_port, rate)


class UdpEndpoint:
    """A bound UDP socket answering the last sender (or its default remote), with its own MAVLink codec."""

    def __init__(self, name: str, cfg: EndpointConfig, sysid: int, compid: int) -> None:
        self.name = name
        self.cfg = cfg
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        self.sock.bind((cfg.bind_host, cfg.bind_port))
        self.address = self.sock.getsockname()
        self.remote: tuple[str, int] = (cfg.remote_host, cfg.remote_port)
        self.peer: tuple[str, int] | None = None
        self.codec = new_codec(sysid, compid)
        self.queue: deque[mavlink.MAVLink_message] = deque(maxlen=QUEUE_MAX)  # a flood of requests drops
        # the oldest answers (a ground station asks again for the parameters it missed), never grows
        self._pending: list[bytearray] = []
        self.sent = 0
        self.received = 0

    def receive(self) -> list[mavlink.MAVLink_message]:
        out: list[mavlink.MAVLink_message] = []
        for _ in range(MAX_DATAGRAMS_PER_POLL):
            try:
                data, addr = self.sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # ICMP port unreachable from a remote not listening
                continue
            self.peer = addr
            try:
                msgs = self.codec.parse_buffer(data) or []
            except mavlink.MAVError:
                continue
            for m in msgs:
                if m.get_type() != "BAD_DATA":
                    self.received += 1
                    out.append(m)
        return out

    def send(self, msg: mavlink.MAVLink_message) -> None:
        """Queue one message for the next `flush` (messages of one poll share datagrams, as PX4 does)."""
        buf = encode(self.codec, msg)
        if self._pending and len(self._pending[-1]) + len(buf) <= MAX_DATAGRAM:
            self._pending[-1] += buf
        else:
            self._pending.append(bytearray(buf))
        self.sent += 1

    def flush(self) -> None:
        """Send the queued datagrams (best effort: nobody listening, or a full buffer, loses them)."""
        dest = self.peer or self.remote
        for datagram in self._pending:
            try:
                self.sock.sendto(datagram, dest)
            except OSError:
                pass
        self._pending.clear()

    def close(self) -> None:
        self.sock.close()


READY_TEXT = "Ready to arm"


class GcsLink:
    """The GCS endpoints, the protocol state machines over them and the telemetry streams."""

    def __init__(self, commander: Commander, endpoints: list[EndpointConfig], sysid: int = 1,
                 compid: int = mavlink.MAV_COMP_ID_AUTOPILOT1, clock: Callable[[], float] = time.monotonic,
                 loop_stats: Callable[[], dict[str, float]] | None = None,
                 log: Callable[[str], None] | None = None) -> None:
        self.commander = commander
        self.handler_errors = 0  # messages dropped because handling them raised (a bug: reported)
        self._report = None if log is None else (lambda text: log(f"GCS link: {text}"))
        self._log = log
        self._ready = False  # armable at the last heartbeat (announced on the change)
        self.sysid = sysid
        self.compid = compid
        self.clock = clock
        self.endpoints = {f"ep{i}": UdpEndpoint(f"ep{i}", cfg, sysid, compid) for i, cfg in enumerate(endpoints)}
        self.schedulers = {name: StreamScheduler(control_intervals(ep.cfg.rate_hz))
                           for name, ep in self.endpoints.items()}
        self.telemetry = Telemetry(commander, commander.ltp, sysid, loop_stats)
        rates = {f"SR{i}_HZ": (ep.cfg.rate_hz, self._rate_setter(name))
                 for i, (name, ep) in enumerate(self.endpoints.items())}
        controller = commander.controller
        table = build_table(controller, commander.settings,
                            on_mass=lambda m: setattr(commander, "weight_N", m * controller.airframe.gravity),
                            stream_rates=rates)
        self.params = ParamProtocol(table, self.send, self.queue, commander.statustext, self.broadcast)
        self.missions = MissionProtocol(commander.store, self.send, deny_change=commander.deny_mission_change,
                                        check_mission=lambda items: check_mission(
                                            items, commander.ltp, commander.settings, commander.detector.landed),
                                        set_current=commander.set_current_item, statustext=commander.statustext,
                                        clock=clock)
        self.commands = CommandHandler(commander, self.telemetry, self.schedulers, self.answer, sysid, compid, clock,
                                       failure_enabled=lambda: table.get(FAILURE_INJECTION_PARAM) == 1.0)
        self._next_heartbeat = 0.0
        self._last_snapshot: object | None = None

    def _rate_setter(self, name: str) -> Callable[[float], None]:
        def apply(hz: float) -> None:
            for mid in CONTROL_STREAMS:
                self.schedulers[name].set_default(mid, 1.0 / hz if hz > 0 else None)
        return apply

    def describe(self) -> str:
        return ", ".join(f"{ep.address[0]}:{ep.address[1]} -> {ep.remote[0]}:{ep.remote[1]} "
                         f"({ep.cfg.rate_hz:g} Hz)" for ep in self.endpoints.values())

    # --- output -------------------------------------------------------------------------
    def send(self, peer: Peer, msg: mavlink.MAVLink_message) -> None:
        self.endpoints[peer.link].send(msg)

    def queue(self, peer: Peer, msgs: list[mavlink.MAVLink_message]) -> None:
        self.endpoints[peer.link].queue.extend(msgs)

    def broadcast(self, msg: mavlink.MAVLink_message) -> None:
        for ep in self.endpoints.values():
            ep.send(msg)

    def answer(self, peer: Peer, msg: mavlink.MAVLink_message) -> None:
        """A command's answer. The events its handling raised go out first, so that a ground
        station holding the COMMAND_ACK has already received the STATUSTEXT that explains it
        ("Arming denied: ..."), not only the texts of earlier events."""
        self._flush_events()
        self.send(peer, msg)

    def _flush_events(self) -> None:
        c = self.commander
        if c.outbox:
            events, c.outbox = c.outbox, []
            for msg in events:
                self.broadcast(msg)

    def heartbeat(self) -> mavlink.MAVLink_heartbeat_message:
        c = self.commander
        return mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_OCTOROTOR, mavlink.MAV_AUTOPILOT_GENERIC, base_mode(c.armed, c.mode),
            c.mode.custom_mode, system_state(c.armed, c.lost), 3)

    # --- the loop's call ----------------------------------------------------------------
    def poll(self) -> None:
        """Receive and dispatch, run timeouts and failsafes, send heartbeat, streams, events and bursts."""
        now = self.clock()
        for ep in self.endpoints.values():
            for msg in ep.receive():
                self._dispatch_isolated(msg, Peer(ep.name, msg.get_srcSystem(), msg.get_srcComponent()), now)
        self.missions.poll()
        c = self.commander
        c.poll_wall(now)
        if now >= self._next_heartbeat:
            self.broadcast(self.heartbeat())
            self._next_heartbeat = now + HEARTBEAT_PERIOD_S
            self._announce_readiness()
        snap = c.last
        if snap is not None and snap is not self._last_snapshot:
            self._last_snapshot = snap
            self.telemetry.observe(snap)
            for name, ep in self.endpoints.items():
                for mid in self.schedulers[name].due(snap.t):
                    for msg in self.telemetry.build(mid, snap) or ():
                        ep.send(msg)
        self._flush_events()
        for ep in self.endpoints.values():
            for _ in range(min(BURST, len(ep.queue))):
                ep.send(ep.queue.popleft())
            ep.flush()

    def _announce_readiness(self) -> None:
        """Say it once each time the disarmed vehicle becomes armable ("Ready to arm", as PX4's
        "Ready for takeoff"): a STATUSTEXT for ground stations, a line for whoever reads the log."""
        c = self.commander
        ready = not c.armed and not c.prearm_failures()
        if ready and not self._ready:
            c.statustext(mavlink.MAV_SEVERITY_INFO, READY_TEXT)
            if self._log is not None:
                self._log(f"{READY_TEXT.lower()}: pre-arm checks pass")
        self._ready = ready

    def _dispatch_isolated(self, msg: mavlink.MAVLink_message, peer: Peer, now: float) -> None:
        """dispatch(), but a message whose handling raises is counted, reported and dropped:
        nothing a ground station sends may stop the control loop this runs in. The protocols
        validate what they read (tests/test_fuzz.py), so a count above zero is a bug."""
        try:
            self.dispatch(msg, peer, now)
        except Exception as exc:  # the isolation boundary between the GCS link and the flight loop
            self.handler_errors += 1
            report_dropped(self._report, self.handler_errors, msg, exc, f" from {peer.sysid}/{peer.compid}")

    def dispatch(self, msg: mavlink.MAVLink_message, peer: Peer, now: float) -> None:
        """Route one message to its protocol (messages for other systems or components are ignored)."""
        if peer.sysid == self.sysid and peer.compid == self.compid:
            return  # our own, echoed
        t = msg.get_type()
        if t == "HEARTBEAT":
            if peer.sysid != self.sysid and msg.type == mavlink.MAV_TYPE_GCS:  # PX4: only a GCS's counts
                self.commander.gcs_heartbeat(now)
            return
        if t in _TARGETED:
            if not self.commands.for_us(msg.target_system, msg.target_component):
                return
            if t == "SET_POSITION_TARGET_LOCAL_NED":
                self.commander.offboard_setpoint(msg, now)
            elif not self.missions.handle(msg, peer):
                self.params.handle(msg, peer)
            return
        self.commands.handle(msg, peer)

    def close(self) -> None:
        for ep in self.endpoints.values():
            ep.close()
