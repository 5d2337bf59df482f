"""Bridge latency: Zenoh setpoint published -> SET_ATTITUDE_TARGET datagram received by a
pymavlink peer, and Zenoh mocap -> VISION_POSITION_ESTIMATE out, at 200 Hz for 20 s.

    python bench/bridge_latency.py [--rate 200] [--duration 20]

Runs `uam bridge` as its own process (as deployed); this process is both the
Zenoh publisher and the FCU-side UDP peer, so both timestamps come from one
clock. Targets on this machine: p50 <= 200 us, p99 <= 1 ms.
Last line: {"bench": "bridge_latency", ...}.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from bridge.msgs import AttitudeSetpoint, ControllerKind, Keys, MocapSample, encode  # noqa: E402
from uam.config.links import ZenohConfig  # noqa: E402
from uam.transport import open_session  # noqa: E402

BASELINE_RELAY = r"""
import json, socket, sys, time, threading
sys.setswitchinterval(0.0002)
import zenoh
from pymavlink.dialects.v20 import common as m2
from bridge.msgs import Keys, MocapSample, decode
zport, peer = int(sys.argv[1]), int(sys.argv[2])
mav = m2.MAVLink(None, 1, 191)
sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
sp = m2.MAVLink_set_attitude_target_message(0, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.5).pack(mav)
cfg = zenoh.Config.from_json5(json.dumps({"mode": "peer", "listen": {"endpoints": [f"tcp/127.0.0.1:{zport}"]},
    "scouting": {"multicast": {"enabled": False}}}))
k = Keys("uam1")
with zenoh.open(cfg) as s:
    s.declare_subscriber(k.setpoint_attitude, lambda smp: sock.sendto(sp, ("127.0.0.1", peer)))
    def on_mocap(smp):
        m = decode(MocapSample, smp.payload.to_bytes())
        sock.sendto(m2.MAVLink_vision_position_estimate_message(m.t_us, 0, 0, 0, 0, 0, 0).pack(mav), ("127.0.0.1", peer))
    s.declare_subscriber(k.mocap, on_mocap)
    print(json.dumps({"bridge": "ready", "vehicle": "uam1"}), flush=True)
    threading.Event().wait()
"""


def pct(xs: list[float], p: float) -> float:
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(round(p / 100.0 * (len(xs) - 1))))]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rate", type=float, default=200.0)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--baseline", action="store_true",
                    help="replace the bridge by a minimal relay (Zenoh callback -> sendto of a fixed datagram): "
                         "the floor that Zenoh, UDP and Python set on this machine right now")
    args = ap.parse_args()
    sys.setswitchinterval(0.0002)  # as the bridge does: Zenoh threads hand over quickly

    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.bind(("127.0.0.1", 0))
    peer.settimeout(0.05)
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    zport = s.getsockname()[1]
    s.close()
    argv = [sys.executable, "-m", "uam.commands.bridge_cmd", "--set", f"bridge.fcu_url=udp://127.0.0.1:0@127.0.0.1:{peer.getsockname()[1]}",
            "--set", f"zenoh.listen=[tcp/127.0.0.1:{zport}]", "--set", f"bridge.vision_rate_hz={min(200.0, args.rate)}",
            "--set", "bridge.setpoint_timeout_s=1.0", "--log-level", "WARNING"]
    if args.baseline:
        argv = [sys.executable, "-c", BASELINE_RELAY, str(zport), str(peer.getsockname()[1])]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, text=True, cwd=ROOT, start_new_session=True)
    try:
        ready = json.loads(proc.stdout.readline())
        assert ready.get("bridge") == "ready", ready
        keys = Keys(ready["vehicle"])
        parser = mavlink2.MAVLink(None)
        with open_session(ZenohConfig(mode="peer", connect=(f"tcp/127.0.0.1:{zport}",))) as session:
            sp_pub = session.declare_publisher(keys.setpoint_attitude)
            mc_pub = session.declare_publisher(keys.mocap)
            t_end = time.monotonic() + 5
            while not (sp_pub.matching_status.matching and mc_pub.matching_status.matching):
                if time.monotonic() > t_end:
                    raise SystemExit("bridge subscribers not matched within 5 s")
                time.sleep(0.01)
            time.sleep(0.5)

            def wait_for(msg_type: str, pred) -> int | None:
                deadline = time.perf_counter() + 0.05
                while time.perf_counter() < deadline:
                    try:
                        data = peer.recv(65535)
                    except socket.timeout:
                        return None
                    t = time.perf_counter_ns()
                    for m in parser.parse_buffer(data) or []:
                        if m.get_type() == msg_type and pred(m):
                            return t
                return None

            sp_lat: list[float] = []
            mc_lat: list[float] = []
            lost = {"setpoint": 0, "mocap": 0}
            period = 1.0 / args.rate
            n = int(args.duration * args.rate)
            warmup = int(0.5 * args.rate)
            t_next = time.perf_counter()
            for i in range(1, n + warmup + 1):
                t_us = i * int(1e6 / args.rate)
                sp = AttitudeSetpoint(t_us=t_us, seq=i, q_enu_flu_wxyz=(1.0, 0.0, 0.0, 0.0), thrust_n=40.0 + (i % 50) * 0.1,
                                      controller=ControllerKind.EXTERNAL)
                payload = encode(sp)
                t0 = time.perf_counter_ns()
                sp_pub.put(payload)
                t1 = wait_for("SET_ATTITUDE_TARGET", lambda m: True)
                mc = MocapSample(t_us=t_us, seq=i, pos_enu_m=(1.0, 2.0, 3.0), vel_enu_mps=(0.0, 0.0, 0.0),
                                 q_enu_flu_wxyz=(1.0, 0.0, 0.0, 0.0), valid=True)
                payload = encode(mc)
                t2 = time.perf_counter_ns()
                mc_pub.put(payload)
                t3 = wait_for("VISION_POSITION_ESTIMATE", lambda m, t_us=t_us: m.usec == t_us)
                if i > warmup:
                    if t1 is None:
                        lost["setpoint"] += 1
                    else:
                        sp_lat.append((t1 - t0) / 1000.0)
                    if t3 is None:
                        lost["mocap"] += 1
                    else:
                        mc_lat.append((t3 - t2) / 1000.0)
                t_next += period
                delay = t_next - time.perf_counter()
                if delay > 0:
                    time.sleep(delay)
                else:
                    t_next = time.perf_counter()
    finally:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)

    res = {"bench": "bridge_latency" if not args.baseline else "bridge_latency_baseline", "rate_hz": args.rate,
           "duration_s": args.duration}
    for name, lat in (("setpoint", sp_lat), ("mocap", mc_lat)):
        if not lat:
            raise SystemExit(f"no {name} samples received")
        res[f"{name}_p50_us"] = round(statistics.median(lat), 1)
        res[f"{name}_p99_us"] = round(pct(lat, 99), 1)
        res[f"{name}_max_us"] = round(max(lat), 1)
        res[f"{name}_samples"] = len(lat)
        res[f"{name}_lost"] = lost[name]
        print(f"{name:9s} Zenoh -> MAVLink datagram: p50 {res[f'{name}_p50_us']:8.1f} us  p99 {res[f'{name}_p99_us']:8.1f} us"
              f"  max {res[f'{name}_max_us']:8.1f} us  ({len(lat)} samples, {lost[name]} lost)")
    print("targets: p50 <= 200 us, p99 <= 1000 us")
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
