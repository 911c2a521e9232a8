"""Opening the ground client's MAVLink link: connection strings, port checks, MAVLink 2 framing.

The link is a pymavlink `mavutil` connection whose codec is the common dialect's MAVLink 2
`MAVLink` object, taken from the dialect module itself: nothing here switches pymavlink's
process-wide dialect or sets MAVLINK20 in the environment, and mavutil is imported only when
a link is opened (importing it sets MAVLINK_DIALECT in the environment if unset).
"""
from __future__ import annotations

import errno
import socket
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from gcs_tools.transfers import VehicleError
from octo_core.ports import API_REMOTE_PORT

DEFAULT_CONNECT = f"udpin:127.0.0.1:{API_REMOTE_PORT}"  # the autopilot's API endpoint (PX4 SITL style)
SCRIPT_SYSTEM_ID = 245  # MAVSDK's id for a ground script; ground stations use 255
GCS_COMPONENT_ID = mavlink.MAV_COMP_ID_MISSIONPLANNER  # 190
NETWORK_SCHEMES = ("udpin", "udpout", "udp", "tcp", "tcpin")


class LinkError(VehicleError):
    """The MAVLink connection could not be opened."""


def check_port(connect: str, instance: int = 0) -> None:
    """ValueError when the port of a network connection string (plus `instance`) is outside
    0-65535 (a serial string's number is its baud rate: not checked)."""
    port = connect.rpartition(":")[2]
    if connect.partition(":")[0] in NETWORK_SCHEMES and port.isdigit() and not 0 <= int(port) + instance <= 65535:
        raise ValueError(f"port {int(port) + instance} of {connect!r}"
                         f"{f' + instance {instance}' if instance else ''} is outside 0-65535")


def with_instance(connect: str, instance: int) -> str:
    """The connection string with `instance` added to its port (PX4 SITL instance N: port + N);
    ValueError when there is no port, or it ends up outside 0-65535."""
    head, sep, port = connect.rpartition(":")
    if instance != 0 and (not sep or not port.isdigit()):
        raise ValueError(f"--instance needs a connection with a port, got {connect!r}")
    check_port(connect, instance)
    return connect if instance == 0 else f"{head}:{int(port) + instance}"


def _check_udp_port(connect: str) -> None:
    """Refuse a UDP port another program already listens on: pymavlink binds with SO_REUSEADDR,
    so without this check two programs would share the port and each see only part of the traffic."""
    scheme, _, rest = connect.partition(":")
    if scheme not in ("udpin", "udp"):
        return
    host, _, port_text = rest.rpartition(":")
    if not port_text.isdigit() or int(port_text) == 0:
        return
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        probe.bind((host or "0.0.0.0", int(port_text)))
    except OSError as exc:
        if exc.errno == errno.EADDRINUSE:
            raise LinkError(f"UDP port {port_text} is already in use by another program (another octo-gcs, "
                            f"QGroundControl, MAVSDK?); stop it, use --instance, or connect to the other "
                            f"endpoint (udpin:127.0.0.1:14550)") from None
        raise LinkError(f"cannot bind {connect}: {exc.strerror}") from None
    finally:
        probe.close()


def open_mavlink(connect: str, source_system: int = SCRIPT_SYSTEM_ID,
                 source_component: int = GCS_COMPONENT_ID) -> Any:
    """A pymavlink connection (MAVLink 2, common dialect) for a connection string.

    udpin:HOST:PORT listens and answers the last sender; udpout:HOST:PORT sends first;
    tcp:HOST:PORT connects (and reconnects); serial: /dev/ttyX[,BAUD] or DEVICE:BAUD as mavutil reads it.
    """
    from pymavlink import mavutil

    try:
        check_port(connect)
    except ValueError as exc:
        raise LinkError(str(exc)) from None
    _check_udp_port(connect)
    try:
        conn = mavutil.mavlink_connection(connect, source_system=source_system, source_component=source_component,
                                          autoreconnect=True, retries=1)
    except (OSError, ValueError, OverflowError) as exc:
        raise LinkError(f"cannot open {connect}: {exc}") from None
    conn.mav = mavlink.MAVLink(conn, srcSystem=source_system, srcComponent=source_component)
    conn.mav.robust_parsing = True
    conn.WIRE_PROTOCOL_VERSION = mavlink.WIRE_PROTOCOL_VERSION  # "2.0": mavutil switches no dialect on a v2 frame
    return conn
