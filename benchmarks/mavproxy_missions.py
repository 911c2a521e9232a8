"""MAVProxy's `wp load` of every mission file `octo-gcs mission` writes: each flies or is refused
with a clear message, and none leaves the vehicle armed and stuck on the ground.

    .venv/bin/python benchmarks/mavproxy_missions.py --mavproxy /path/to/mavproxy.py [--instance 6]

MAVProxy is not a dependency (install it anywhere: `pip install MAVProxy`). The script starts
`octo-sim up --speed max`, MAVProxy on the ground stations' port 14550 driven through its
stdin as a user would type (`wp load FILE`, `arm throttle`, `long MISSION_START 0 0`), and
watches the vehicle on the API port. For each of step/circle x local/global x
spec/qgc/mavproxy it prints what MAVProxy and the vehicle said and how it ended: "flew"
(mission complete, landed, disarmed), "refused" (upload or arming refused with a text; the
mission is cleared before each file, so nothing else flies instead), or
"STUCK" (armed on the ground 20 s after the start: the failure this checks for).
"""
from __future__ import annotations

import argparse
import itertools
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink

from octo_core.ports import StackPorts

OCTO_SIM = [sys.executable, "-m", "gcs_tools.orchestrator.sim_cli"]  # octo-sim, from this interpreter

FLIGHT_BOUND_S = 180.0
STUCK_AFTER_S = 20.0


class Watcher(threading.Thread):
    """The vehicle as the API port shows it: armed, landed state, texts, items reached."""

    def __init__(self, port: int) -> None:
        super().__init__(daemon=True)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.2)
        self.parser = mavlink.MAVLink(None)
        self.armed = False
        self.on_ground = True
        self.complete = False
        self.texts: list[str] = []
        self.running = True

    def run(self) -> None:
        while self.running:
            try:
                data = self.sock.recv(65535)
            except TimeoutError:
                continue
            for m in self.parser.parse_buffer(data) or []:
                kind = m.get_type()
                if kind == "HEARTBEAT" and m.get_srcComponent() == 1:
                    self.armed = bool(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                elif kind == "EXTENDED_SYS_STATE":
                    self.on_ground = m.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND
                elif kind == "STATUSTEXT":
                    self.texts.append(m.text)
                    if m.text.startswith("Mission complete"):
                        self.complete = True

    def close(self) -> None:
        self.running = False
        self.join(timeout=2)
        self.sock.close()


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--mavproxy", required=True, help="the mavproxy.py to run")
    p.add_argument("--instance", type=int, default=6, help="octo-sim up --instance (default: %(default)s)")
    args = p.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="mavproxy-missions-"))
    files = []
    for case, frame, flavour in itertools.product(("step", "circle"), ("local", "global"), ("spec", "qgc", "mavproxy")):
        path = tmp / f"{case}-{frame}-{flavour}.txt"
        extra = ["--turns", "1"] if case == "circle" else ["--hold", "3"]
        subprocess.run([sys.executable, "-m", "gcs_tools.gcs_cli", "mission", case, *extra, "--frame", frame,
                        "--flavour", flavour, "--out", str(path)], check=True, capture_output=True)
        files.append(path)
    up = subprocess.Popen([*OCTO_SIM, "up", "--instance", str(args.instance),
                           "--speed", "max", "--no-bridge"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    ports = StackPorts.for_instance(args.instance)
    watcher = Watcher(ports.api_remote)
    watcher.start()
    mav_log = tmp / "mavproxy.log"
    with mav_log.open("w") as log:
        mp = subprocess.Popen([args.mavproxy, f"--master=udpin:127.0.0.1:{ports.gcs_remote}",
                               f"--target-system={1 + args.instance}",
                               "--default-modules=wp,mode,arm,cmdlong,param,signing,log"],
                              stdin=subprocess.PIPE, stdout=log, stderr=subprocess.STDOUT, text=True, cwd=tmp)

    def say(line: str) -> None:
        assert mp.stdin is not None
        mp.stdin.write(line + "\n")
        mp.stdin.flush()

    results = []
    try:
        time.sleep(15.0)  # the stack compiles and MAVProxy meets the vehicle
        for path in files:
            deadline = time.monotonic() + 30
            while (watcher.armed or not watcher.on_ground) and time.monotonic() < deadline:
                time.sleep(0.2)
            watcher.texts.clear()
            watcher.complete = False
            mark = len(mav_log.read_text(errors="replace"))
            say("wp clear")  # a refused upload leaves the previous mission: do not fly that one
            time.sleep(2.0)
            say(f"wp load {path}")
            time.sleep(3.0)
            say("arm throttle")
            time.sleep(2.0)
            say("long MISSION_START 0 0")
            start = time.monotonic()
            outcome = "refused"
            while time.monotonic() - start < FLIGHT_BOUND_S:
                time.sleep(0.5)
                if watcher.complete and not watcher.armed and watcher.on_ground:
                    outcome = "flew"
                    break
                if watcher.armed and watcher.on_ground and time.monotonic() - start > STUCK_AFTER_S:
                    outcome = "STUCK"
                    break
                if not watcher.armed and time.monotonic() - start > 5.0 and not watcher.complete and watcher.on_ground:
                    break  # refused, or disarmed by itself: the texts say which
            if any(t.startswith("Mission rejected") for t in watcher.texts) and outcome != "STUCK":
                outcome = "refused"
            said = mav_log.read_text(errors="replace")[mark:]
            mp_lines = [line.strip() for line in said.splitlines()
                        if any(k in line for k in ("waypoint", "Mission", "denied", "ACK", "refused", "Got MISSION"))]
            results.append((path.name, outcome, watcher.texts[:4], mp_lines[:3]))
            print(f"{path.name:28} {outcome:8} vehicle: {' | '.join(watcher.texts[:4])[:150]}", flush=True)
            print(f"{'':28} {'':8} MAVProxy: {' | '.join(mp_lines[:3])[:150]}", flush=True)
            if outcome == "STUCK":
                say("disarm force")
    finally:
        say("quit") if mp.poll() is None else None
        try:
            mp.wait(timeout=10)
        except subprocess.TimeoutExpired:
            mp.kill()
        up.send_signal(signal.SIGINT)
        up.wait(timeout=30)
        watcher.close()
    flew = sum(r[1] == "flew" for r in results)
    stuck = sum(r[1] == "STUCK" for r in results)
    print(f"\n{len(results)} files: {flew} flew, {len(results) - flew - stuck} refused with a message, {stuck} stuck "
          f"(MAVProxy's log: {mav_log})")
    return 1 if stuck else 0


if __name__ == "__main__":
    sys.exit(main())
