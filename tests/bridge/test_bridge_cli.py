"""`uam bridge` as a command: its flags, and --instance N (ports +N as PX4 SITL, keys uam/<vehicle>-N)."""

from __future__ import annotations

import subprocess

from bridge.msgs import FcuState, Keys
from tests.bridge.conftest import UAM, Collector, start_bridge, start_fake_fcu, zenoh_session
from tests.support.ports import free_instance, free_port

FCU_LOCAL_BASE = 14030  # the MAVLink bases tests/support/ports.free_instance() reserves (+ N)


def test_instance_offsets_ports_and_keys():
    """--instance N: +N on endpoint ports (as PX4 SITL) and the key prefix uam/<vehicle>-N."""
    n = free_instance()  # FCU_LOCAL_BASE + n is reserved for this test
    fcu, ready = start_fake_fcu()
    zport = free_port()
    bridge, bready = start_bridge(f"udp://127.0.0.1:{FCU_LOCAL_BASE}@127.0.0.1:{ready['port'] - n}", zport,
                                  extra=("--instance", str(n)))
    try:
        assert bready["endpoints"]["fcu"]["local"][1] == FCU_LOCAL_BASE + n and bready["vehicle"] == f"uam1-{n}"
        with zenoh_session(zport) as sess:
            Collector(sess, Keys(f"uam1-{n}").fcu_state, FcuState).wait(lambda m: m.connected, 15)
    finally:
        bridge.stop()
        fcu.stop()


def test_cli_registration():
    out = subprocess.run([UAM, "bridge", "--help"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr[-2000:]
    for flag in ("--config", "--set", "--seed", "--instance", "--pacing", "--speed"):
        assert flag in out.stdout
