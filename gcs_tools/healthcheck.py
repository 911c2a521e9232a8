"""Healthy while the simulator link steps: the autopilot's ATTITUDE shows simulated time advancing.

A container healthcheck (docker/compose.yaml). The autopilot sends telemetry to this port
from an endpoint of its own (`--gcs udp:127.0.0.1:14595:127.0.0.1:14596:10`). ATTITUDE is
a stream of the control tick, stamped with simulated time, and sent only when a new tick
has run: two of them with increasing time_boot_ms prove that octo-sitl and octo-autopilot
exchange steps. HEARTBEAT would not (it goes out on the wall clock, stepping or not), nor a
bound port; connecting to octo-sitl's port would replace the autopilot's connection.

    python -m gcs_tools.healthcheck [--listen 127.0.0.1:14596] [--timeout 4]

Exit status 0 and "stepping: ..." or 1 and the reason.
"""
from __future__ import annotations

import argparse
import sys

from gcs_tools.udp_listen import udp_messages

DEFAULT_LISTEN = "127.0.0.1:14596"
DEFAULT_TIMEOUT_S = 4.0


def simulated_time_advances(host: str, port: int, timeout_s: float) -> tuple[bool, str]:
    """Listen on UDP host:port for up to `timeout_s`: (True, what) once two ATTITUDE messages
    show increasing time_boot_ms, else (False, why)."""
    first: int | None = None
    last: int | None = None
    try:
        for msg in udp_messages(port, timeout_s, host):
            if msg is None or msg.get_type() != "ATTITUDE":
                continue
            first = msg.time_boot_ms if first is None else first
            last = msg.time_boot_ms
            if last > first:
                return True, f"stepping: simulated time {first / 1e3:.3f} -> {last / 1e3:.3f} s"
    except OSError as exc:
        return False, f"cannot listen on {host}:{port}: {exc}"
    if first is None or last is None:  # both are set at the first ATTITUDE
        return False, f"no ATTITUDE on {host}:{port} in {timeout_s:g} s (autopilot down or not flying a tick)"
    return False, f"simulated time stuck at {last / 1e3:.3f} s for {timeout_s:g} s (simulator link not stepping)"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m gcs_tools.healthcheck", description=__doc__.split("\n")[0])
    p.add_argument("--listen", default=DEFAULT_LISTEN, metavar="HOST:PORT",
                   help="UDP address the autopilot sends telemetry to (default: %(default)s)")
    p.add_argument("--timeout", type=float, default=DEFAULT_TIMEOUT_S, metavar="S",
                   help="seconds to wait for simulated time to advance (default: %(default)s)")
    args = p.parse_args(argv)
    host, _, port = args.listen.rpartition(":")
    if not host or not port.isdigit() or not args.timeout > 0:
        p.error(f"--listen HOST:PORT and --timeout > 0, got {args.listen!r} and {args.timeout}")
    ok, text = simulated_time_advances(host, int(port), args.timeout)
    print(text, file=sys.stdout if ok else sys.stderr)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
