"""The controller node's Zenoh intake: an exception while handling an input is a bug, counted apart
(NodeCounters.exceptions), logged once per input with its traceback, and the node goes on; it is no
refusal (a sample that cannot be used is refused and counted without raising: test_controller_process.py).

The node in-process on a real Zenoh session, fed by a second real session; the broken handler stands
in for a bug in the control path (no input is known to raise)."""

from __future__ import annotations

import logging

from bridge.msgs import ControllerStatus, Keys, MocapSample
from controller.node import ControllerNode
from tests.support.ports import zenoh_endpoint
from tests.support.wait import wait_matched, wait_until
from uam.config import load_config
from uam.config.links import ZenohConfig
from uam.transport import Mailbox, TypedPublisher, open_session


def _sample(t_us: int) -> MocapSample:
    return MocapSample(t_us=t_us, seq=t_us, pos_enu_m=(0.0, 0.0, 1.0), vel_enu_mps=(0.0, 0.0, 0.0),
                       q_enu_flu_wxyz=(1.0, 0.0, 0.0, 0.0), valid=True)


def test_an_input_that_raises_is_counted_logged_once_and_the_node_goes_on(caplog) -> None:
    endpoint = zenoh_endpoint()
    keys = Keys("ctl-exc")
    cfg = load_config(None)
    node_cfg = ZenohConfig(listen=(endpoint,), gossip_scouting=False)
    test_cfg = ZenohConfig(connect=(endpoint,), gossip_scouting=False)
    with open_session(node_cfg) as node_session, open_session(test_cfg) as session:
        node = ControllerNode(node_session, cfg, keys, "pd", lockstep=False)
        statuses = Mailbox(session, keys.controller_status, ControllerStatus)
        try:
            pub = TypedPublisher(session, keys.mocap, MocapSample)
            wait_matched(pub)

            def broken(sample) -> None:
                raise ZeroDivisionError("a bug")

            node._handle_sample = broken  # type: ignore[method-assign]
            with caplog.at_level(logging.ERROR, logger="controller.node"):
                for k in range(3):
                    pub.put(_sample(1000 * (k + 1)))
                wait_until(lambda: node.spin_once(0.05) is not None and node.counters.exceptions >= 3, 10.0,
                           "three samples handled", detail=lambda: node.counters)
            assert node.counters.exceptions == 3 and node.counters.refused == 0
            assert len([r for r in caplog.records if r.exc_info is not None]) == 1, "the traceback once per input"
            del node._handle_sample  # the bug fixed: the same node handles the next sample (not engaged: a status)
            wait_matched(node._status_pub)
            pub.put(_sample(5000))
            wait_until(lambda: node.spin_once(0.05) is not None and statuses.latest() is not None, 10.0,
                       "a ControllerStatus for the next sample")
            assert node.counters.exceptions == 3
        finally:
            statuses.undeclare()
            node.close()
