"""Byte transports of the simulator link (TCP, UDP, serial) and the connection strings naming them.

Connection strings (mavutil's spelling):

    tcp:HOST:PORT        TCP client (the autopilot, as PX4 connects to its simulator)
    tcpin:HOST:PORT      TCP server (octo-sitl; default 127.0.0.1:4560)
    udp:HOST:PORT        UDP, sending to HOST:PORT (and hearing its answers)
    udpin:HOST:PORT      UDP, bound to HOST:PORT, answering the last peer heard
    serial:DEVICE:BAUD   a serial port (hardware-in-the-loop rehearsal), e.g. serial:/dev/ttyUSB0:921600

The sockets are our own rather than `mavutil`'s because the simulator link needs three
things mavutil's classes do not give: a TCP server that notices its client's EOF and
accepts the next one (mavtcpin keeps the dead socket), a client that retries until a
deadline without printing, and a serial port without pyserial (termios, so a pty pair can
stand in for a cable in tests). MAVLink framing over these links: octo_core.transport.
"""
from __future__ import annotations

import errno
import os
import select
import socket
import termios
import time
import tty
from abc import ABC, abstractmethod
from dataclasses import dataclass

SCHEMES = ("tcp", "tcpin", "udp", "udpin", "serial")
_READ_CHUNK = 65536
_WRITE_TIMEOUT_S = 1.0


@dataclass(frozen=True)
class Endpoint:
    """A parsed connection string."""

    scheme: str
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0

    def __str__(self) -> str:
        if self.scheme == "serial":
            return f"serial:{self.device}:{self.baud}"
        return f"{self.scheme}:{self.host}:{self.port}"


def parse_endpoint(text: str, default_scheme: str = "tcp") -> Endpoint:
    """Parse a connection string; a bare HOST:PORT takes `default_scheme`."""
    parts = text.strip().split(":")
    if parts[0] not in SCHEMES:
        parts = [default_scheme, *parts]
    scheme = parts[0]
    if scheme == "serial":
        if len(parts) < 3 or not parts[1]:
            raise ValueError(f"serial connection must be serial:DEVICE:BAUD, got {text!r}")
        device, baud_text = ":".join(parts[1:-1]), parts[-1]
        try:
            baud = int(baud_text)
        except ValueError as exc:
            raise ValueError(f"serial baud rate must be an integer, got {baud_text!r}") from exc
        if not hasattr(termios, f"B{baud}"):
            raise ValueError(f"unsupported serial baud rate {baud}")
        return Endpoint(scheme, device=device, baud=baud)
    if len(parts) != 3 or not parts[1]:
        raise ValueError(f"connection must be {scheme}:HOST:PORT, got {text!r}")
    try:
        port = int(parts[2])
    except ValueError as exc:
        raise ValueError(f"port must be an integer, got {parts[2]!r}") from exc
    lowest = 0 if scheme in ("tcpin", "udpin") else 1  # a server may ask for any free port (0)
    if not lowest <= port < 65536:
        raise ValueError(f"port must be in {lowest}..65535, got {port}")
    return Endpoint(scheme, host=parts[1], port=port)


class ByteLink(ABC):
    """A non-blocking byte pipe. `generation` changes whenever a new peer stream begins."""

    generation: int = 0

    @abstractmethod
    def filenos(self) -> list[int]:
        """File descriptors to wait on for input (or for a connection to accept)."""

    @abstractmethod
    def read(self) -> bytes:
        """Whatever bytes are available now (b"" if none); accepts a pending connection."""

    @abstractmethod
    def write(self, data: bytes) -> bool:
        """Send all of `data`, or nothing when the pipe is full; False if not sent."""

    @property
    @abstractmethod
    def connected(self) -> bool:
        """True while a peer stream is open (for UDP: a peer address is known)."""

    @abstractmethod
    def close(self) -> None: ...

    def describe(self) -> str:
        return type(self).__name__


def _write_all(fd_write, fd: int, data: bytes) -> bool:
    """Write `data` through a non-blocking fd: all of it, or (if the first write is refused) none."""
    try:
        n = fd_write(data)
    except BlockingIOError:
        return False
    view = memoryview(data)[n:]
    deadline = time.monotonic() + _WRITE_TIMEOUT_S
    while view:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            raise TimeoutError("peer is not reading")
        select.select([], [fd], [], remaining)
        try:
            n = fd_write(view)
        except BlockingIOError:
            continue
        view = view[n:]
    return True


class _TcpStream(ByteLink):
    """Reading and writing one connected, non-blocking TCP socket; a broken one is dropped."""

    sock: socket.socket | None = None

    def read(self) -> bytes:
        if self.sock is None:
            return b""
        try:
            data = self.sock.recv(_READ_CHUNK)
        except BlockingIOError:
            return b""
        except OSError:
            self._drop()
            return b""
        if not data:
            self._drop()
        return data

    def write(self, data: bytes) -> bool:
        if self.sock is None:
            return False
        try:
            return _write_all(self.sock.send, self.sock.fileno(), data)
        except OSError:
            self._drop()
            return False

    def _drop(self) -> None:
        if self.sock is not None:
            self.sock.close()
            self.sock = None

    @property
    def connected(self) -> bool:
        return self.sock is not None


class TcpClientLink(_TcpStream):
    """TCP client with TCP_NODELAY; `connect` retries until accepted or a deadline passes."""

    def __init__(self, host: str, port: int) -> None:
        self.address = (host, port)
        self.sock: socket.socket | None = None

    def connect(self, timeout_s: float | None = None, retry_interval_s: float = 0.2) -> bool:
        """Try to connect until `timeout_s` (None: forever); True once connected."""
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while True:
            sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            sock.settimeout(max(0.05, retry_interval_s))
            try:
                sock.connect(self.address)
            except OSError:
                sock.close()
                if deadline is not None and time.monotonic() + retry_interval_s > deadline:
                    return False
                time.sleep(retry_interval_s)
                continue
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            sock.setblocking(False)
            self.sock = sock
            self.generation += 1
            return True

    def filenos(self) -> list[int]:
        return [self.sock.fileno()] if self.sock else []

    def close(self) -> None:
        self._drop()

    def describe(self) -> str:
        return f"tcp:{self.address[0]}:{self.address[1]}"


class TcpServerLink(_TcpStream):
    """TCP server for one peer at a time; a new connection replaces the current one.

    Replacing (rather than refusing) means a half-open socket left by a killed client never
    locks the next one out. Pending connections are looked for at most every ACCEPT_CHECK_S
    while a peer is connected, to keep a syscall off every read of the lockstep exchange.
    """

    ACCEPT_CHECK_S = 0.02

    def __init__(self, host: str, port: int) -> None:
        self.listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.listener.bind((host, port))
        self.listener.listen(1)
        self.listener.setblocking(False)
        self.address = self.listener.getsockname()
        self.sock: socket.socket | None = None
        self.peer: tuple[str, int] | None = None
        self._next_accept = 0.0

    def filenos(self) -> list[int]:
        fds = [self.listener.fileno()]
        if self.sock is not None:
            fds.append(self.sock.fileno())
        return fds

    def _accept(self) -> None:
        now = time.monotonic()
        if now < self._next_accept:  # a connection may wait a few ms; the stream may not
            return
        self._next_accept = now + self.ACCEPT_CHECK_S
        try:
            sock, peer = self.listener.accept()
        except (BlockingIOError, InterruptedError):
            return
        if self.sock is not None:
            self._drop()
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.setblocking(False)
        self.sock, self.peer = sock, peer
        self.generation += 1

    def read(self) -> bytes:
        self._accept()
        return super().read()

    def _drop(self) -> None:
        super()._drop()
        self.peer = None

    def close(self) -> None:
        self._drop()
        self.listener.close()

    def describe(self) -> str:
        return f"tcpin:{self.address[0]}:{self.address[1]}"


class UdpLink(ByteLink):
    """UDP. Bound (udpin) it answers the last sender; otherwise it sends to a fixed address.

    A bound link counts a new sender address as a new peer stream (`generation`).
    """

    def __init__(self, host: str, port: int, bind: bool) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        self.peer: tuple[str, int] | None
        if bind:
            self.sock.bind((host, port))
            self.peer = None
        else:
            self.peer = (host, port)
            self.generation = 1
        self.bind = bind

    def filenos(self) -> list[int]:
        return [self.sock.fileno()]

    def read(self) -> bytes:
        chunks: list[bytes] = []
        while True:
            try:
                data, addr = self.sock.recvfrom(_READ_CHUNK)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # ICMP port unreachable from a peer not up yet
                break
            if self.bind and addr != self.peer:
                self.peer = addr
                self.generation += 1
                chunks.clear()
            chunks.append(data)
        return b"".join(chunks)

    def write(self, data: bytes) -> bool:
        if self.peer is None:
            return False
        try:
            self.sock.sendto(data, self.peer)
        except (BlockingIOError, OSError):
            return False
        return True

    @property
    def connected(self) -> bool:
        return self.peer is not None

    def close(self) -> None:
        self.sock.close()

    def describe(self) -> str:
        kind = "udpin" if self.bind else "udp"
        name = self.sock.getsockname() if self.bind else self.peer
        return f"{kind}:{name[0]}:{name[1]}" if name else kind


class SerialLink(ByteLink):
    """A serial device in raw mode, 8N1, no flow control (POSIX termios)."""

    def __init__(self, device: str, baud: int) -> None:
        self.device = device
        self.fd = os.open(device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        try:
            tty.setraw(self.fd)
            attrs = termios.tcgetattr(self.fd)
            speed = getattr(termios, f"B{baud}")
            attrs[4] = attrs[5] = speed
            attrs[2] &= ~(termios.CRTSCTS | termios.CSTOPB | termios.PARENB)
            attrs[2] |= termios.CLOCAL | termios.CREAD | termios.CS8
            termios.tcsetattr(self.fd, termios.TCSANOW, attrs)
        except (termios.error, OSError):
            os.close(self.fd)
            raise
        self.generation = 1

    def filenos(self) -> list[int]:
        return [self.fd] if self.fd >= 0 else []

    def read(self) -> bytes:
        if self.fd < 0:
            return b""
        try:
            return os.read(self.fd, _READ_CHUNK)
        except (BlockingIOError, InterruptedError):
            return b""
        except OSError as exc:
            if exc.errno == errno.EIO:  # the other end of a pty closed
                return b""
            raise

    def write(self, data: bytes) -> bool:
        if self.fd < 0:
            return False
        try:
            return _write_all(lambda b: os.write(self.fd, b), self.fd, data)
        except (TimeoutError, OSError):
            return False

    @property
    def connected(self) -> bool:
        return self.fd >= 0

    def close(self) -> None:
        if self.fd >= 0:
            os.close(self.fd)
            self.fd = -1

    def describe(self) -> str:
        return f"serial:{self.device}"


def open_link(endpoint: Endpoint) -> ByteLink:
    """Open the byte link an endpoint names (a TCP client is returned unconnected: call connect)."""
    if endpoint.scheme == "tcp":
        return TcpClientLink(endpoint.host, endpoint.port)
    if endpoint.scheme == "tcpin":
        return TcpServerLink(endpoint.host, endpoint.port)
    if endpoint.scheme in ("udp", "udpin"):
        return UdpLink(endpoint.host, endpoint.port, bind=endpoint.scheme == "udpin")
    if endpoint.scheme == "serial":
        return SerialLink(endpoint.device, endpoint.baud)
    raise ValueError(f"unknown connection scheme {endpoint.scheme!r}")
