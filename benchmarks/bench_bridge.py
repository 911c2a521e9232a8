"""Bridge latency: from a MAVLink send to a zenoh subscriber, through `octo-gcs bridge` in its own process.

This process plays the autopilot (pymavlink over UDP loopback: HEARTBEAT at 1 Hz and, each tick,
LOCAL_POSITION_NED, ATTITUDE, POSITION_TARGET_LOCAL_NED, ACTUATOR_OUTPUT_STATUS and the ABSMC
DEBUG_FLOAT_ARRAY at --rate, the autopilot's default stream load) and the subscriber (a zenoh
peer connected to the bridge only, multicast scouting off). The latency of a tick is the time
from just before its LOCAL_POSITION_NED datagram is sent to the subscriber's callback for it,
both read from this process's perf_counter. Targets: median <= 1 ms, p99 <= 5 ms.

    python benchmarks/bench_bridge.py [--seconds 20] [--rate 50] [--json FILE] [--zenoh-config FILE]

Exit code 0 when the targets are met and no sample was lost, 1 otherwise.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import zenoh
from pymavlink.dialects.v20 import common as mavlink

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from gcs_tools.zenoh_bridge import open_session, zenoh_config  # noqa: E402

TARGET_MEDIAN_MS = 1.0
TARGET_P99_MS = 5.0
START_TIMEOUT_S = 20.0


def free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def tick_messages(t_ms: int) -> list[object]:
    """One control tick's streams, position first (the one timed)."""
    k = t_ms * 1e-3
    return [
        mavlink.MAVLink_local_position_ned_message(t_ms, 0.25 * np.sin(k), 0.25 * np.cos(k), -5.0, 0.1, 0.1, 0.0),
        mavlink.MAVLink_attitude_message(t_ms, 0.01, -0.02, 0.0, 0.001, 0.002, 0.0),
        mavlink.MAVLink_position_target_local_ned_message(t_ms, 1, 0, 0.25 * np.sin(k), 0.25 * np.cos(k), -5.0,
                                                          0.1, 0.1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        mavlink.MAVLink_actuator_output_status_message(t_ms * 1000, 0xFFFFFF, [0.5] * 8 + [3.9] * 8 + [350.0] * 8
                                                       + [0.0] * 8),
        mavlink.MAVLink_debug_float_array_message(t_ms * 1000, b"ABSMC", 1, [0.01] * 22 + [0.0] * 36),
    ]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="measurement length (default: %(default)g)")
    ap.add_argument("--rate", type=float, default=50.0, help="control ticks streamed per second (default: %(default)g)")
    ap.add_argument("--json", metavar="FILE", default=None, help="also write the figures as JSON")
    ap.add_argument("--zenoh-config", metavar="FILE", default=None, help="zenoh config for the bridge (default: none)")
    args = ap.parse_args()

    udp_port, zenoh_port = free_port(socket.SOCK_DGRAM), free_port(socket.SOCK_STREAM)
    endpoint = f"tcp/127.0.0.1:{zenoh_port}"
    cmd = [sys.executable, "-m", "gcs_tools.gcs_cli", "bridge", "--connect", f"udpin:127.0.0.1:{udp_port}",
           "--zenoh-listen", endpoint, "--no-zenoh-multicast"]
    if args.zenoh_config:
        cmd += ["--zenoh-config", args.zenoh_config]
    bridge = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True)
    received: dict[int, float] = {}
    lock = threading.Lock()

    def on_position(sample: zenoh.Sample) -> None:
        now = time.perf_counter()
        t_ms = int(round(json.loads(sample.payload.to_bytes())["t_sim_s"] * 1000))
        with lock:
            received.setdefault(t_ms, now)

    session = None
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    heartbeat = mavlink.MAVLink_heartbeat_message(14, 0, 129, 4 << 16 | 4 << 24, 4, 3).pack(mav)
    sent: dict[int, float] = {}
    try:
        deadline = time.monotonic() + START_TIMEOUT_S
        while session is None:
            try:
                session = open_session(zenoh_config("peer", connect=[endpoint], multicast=False))
            except ValueError as exc:
                if time.monotonic() > deadline or bridge.poll() is not None:
                    raise SystemExit("the bridge did not start: "
                                     + (bridge.stderr.read() if bridge.poll() else "")) from exc
                time.sleep(0.2)
        sub = session.declare_subscriber("octo/1/telemetry/position", on_position)
        while not [r for r in session.liveliness().get("octo/1/alive", timeout=0.5) if r.ok]:
            sock.sendto(heartbeat, ("127.0.0.1", udp_port))
            if time.monotonic() > deadline:
                raise SystemExit("the bridge never reported vehicle 1")
        time.sleep(0.5)  # let declarations settle
        period = 1.0 / args.rate
        n_ticks = int(args.seconds * args.rate)
        start = time.perf_counter()
        for k in range(n_ticks):
            t_ms = 1000 + int(round(k * period * 1000))
            packed = [m.pack(mav) for m in tick_messages(t_ms)]
            sent[t_ms] = time.perf_counter()
            for data in packed:
                sock.sendto(data, ("127.0.0.1", udp_port))
            if k % int(args.rate) == 0:
                sock.sendto(heartbeat, ("127.0.0.1", udp_port))
            time.sleep(max(0.0, start + (k + 1) * period - time.perf_counter()))
        time.sleep(0.5)
        sub.undeclare()
    finally:
        if session is not None:
            session.close()
        sock.close()
        bridge.terminate()
        try:
            bridge.wait(timeout=10)
        except subprocess.TimeoutExpired:
            bridge.kill()
            bridge.wait()

    with lock:
        lat = np.array([(received[t] - sent[t]) * 1e3 for t in sent if t in received])
    lost = len(sent) - len(lat)
    figures = {
        "samples": len(sent), "received": int(len(lat)), "lost": lost,
        "median_ms": float(np.median(lat)), "p90_ms": float(np.percentile(lat, 90)),
        "p99_ms": float(np.percentile(lat, 99)), "max_ms": float(np.max(lat)),
        "rate_hz": args.rate, "messages_per_s": 5 * args.rate,
        "machine": f"{os.cpu_count()}-core {platform.machine()}, Python {platform.python_version()}, "
                   f"zenoh {zenoh.__version__ if hasattr(zenoh, '__version__') else '?'}",
    }
    ok = figures["median_ms"] <= TARGET_MEDIAN_MS and figures["p99_ms"] <= TARGET_P99_MS and lost == 0
    print(f"bridge latency over {len(sent)} ticks ({5 * args.rate:g} MAVLink messages/s): median "
          f"{figures['median_ms']:.3f} ms, p90 {figures['p90_ms']:.3f} ms, p99 {figures['p99_ms']:.3f} ms, "
          f"max {figures['max_ms']:.3f} ms, lost {lost}  (targets: median <= {TARGET_MEDIAN_MS:g} ms, "
          f"p99 <= {TARGET_P99_MS:g} ms) -> {'OK' if ok else 'MISSED'}")
    if args.json:
        Path(args.json).write_text(json.dumps(figures, indent=2) + "\n")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
