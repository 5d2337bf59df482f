"""The compose topology, run natively: a Python router stands in for zenohd, every process a client.

The processes run the compose services' commands (uam/stack.py compose_process_args)
with only the addresses swapped: loopback instead of service names, the router's
free port in a copy of config/zenoh/client.json5, and a random --instance so that
this test runs beside others. Clients never talk to each other directly, so a
completed lockstep flight shows the whole chain, the lockstep hellos included
(docs/lockstep.md: repeated until the first tick, so late joiners behind the
router are no problem), went through the router.
"""

from __future__ import annotations

import json
import time

import pytest

from tests.docker.helpers import (
    SHORT_FIGURE8,
    assert_short_figure8,
    client_config_file,
    read_report,
    router_spec,
    rx_grace_used,
    stack_specs,
)
from tests.support.ports import free_instance, free_port
from uam.stack import PROCESSES, ComposeTopology
from uam.supervisor import StopReason, Supervisor

pytestmark = pytest.mark.slow


def test_short_figure8_in_the_compose_topology(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    topo = ComposeTopology(zenoh_config_file=str(client_config_file(tmp_path, endpoint)), sitl_host="127.0.0.1",
                           bridge_host="127.0.0.1", gcs_host="127.0.0.1", instance=free_instance(),
                           runs_dir=str(tmp_path / "runs"))
    report = tmp_path / "router.json"
    # The router is started with the others, in no particular order: the clients wait for it
    # (client.json5 connect.timeout_ms = -1), as containers do.
    specs = [*stack_specs("figure8", topo, SHORT_FIGURE8), router_spec("zenoh", "router.json5", [endpoint], None, report)]
    logs = tmp_path / "logs"
    t0 = time.monotonic()
    # Not essential: the sitl, whose 5 s ack guard ends it with exit 3 while the mission
    # still draws its plots after the last tick (it would turn a complete flight into
    # "aborted"); the mission itself reports a stack that died under it.
    outcome = Supervisor(log_dir=logs).run(specs, primary="mission", timeout_s=150, essential=("zenoh",))
    wall = time.monotonic() - t0
    result_path = tmp_path / "runs" / "figure8-dnn-rise" / "result.json"
    assert result_path.exists(), (outcome, {n: (logs / f"{n}.log").read_text()[-1500:] for n in PROCESSES})
    result = json.loads(result_path.read_text())
    print(f"compose topology: {outcome.reason.value}, wall {wall:.1f} s, rx grace used {rx_grace_used(logs)}, "
          f"tracking {json.dumps(result['tracking'])}")
    assert outcome.reason is StopReason.PRIMARY_EXITED and outcome.primary_exit_code == 0, outcome
    assert_short_figure8(result, logs)
    seen = read_report(report)
    assert sorted(seen.values()).count("client") >= len(PROCESSES), seen  # sitl, bridge, controller, mission
    assert "peer" not in seen.values(), seen
