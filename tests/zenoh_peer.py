"""A separate process for transport tests: publishes samples, serves one service, holds another.

Run as ``python -m tests.zenoh_peer LISTEN_ENDPOINT``; it prints READY, then on
its stdin: ``pub N`` publishes N MocapSamples followed by one garbage payload
(the garbage is last, so the test can use it as the marker that everything
before it has arrived), once the test's subscriber is known (matching status:
Zenoh has no late-joiner delivery); ``quit`` exits (closing the session).

Services: ``fcu/cmd/takeoff`` answers OK or DENIED; ``fcu/cmd/land`` receives
queries and never answers them (it keeps them until quit, so the querier sees a
real timeout instead of an empty reply set).
"""

from __future__ import annotations

import sys
import threading

from bridge.msgs import Keys, MocapSample, ServiceReply, ServiceResult, TakeoffRequest
from tests.support.wait import wait_matched
from uam.config.links import ZenohConfig
from uam.transport import ServiceServer, TypedPublisher, open_session


def main(listen: str) -> int:
    keys = Keys("peer1")
    cfg = ZenohConfig(listen=(listen,))
    with open_session(cfg) as session:
        pub = TypedPublisher(session, keys.mocap, MocapSample)
        raw = session.declare_publisher(keys.mocap)
        wake = threading.Event()

        def takeoff(req: TakeoffRequest) -> ServiceReply:
            if req.altitude_m <= 0:
                return ServiceReply(t_us=req.t_us, seq=req.seq, result=ServiceResult.DENIED, reason="altitude must be > 0")
            return ServiceReply(t_us=req.t_us, seq=req.seq, result=ServiceResult.OK, value=req.altitude_m)

        server = ServiceServer(session, keys.fcu_cmd_takeoff, TakeoffRequest, takeoff, wakeup=wake)
        held: list = []  # a Zenoh query is answered "no more replies" when dropped: keep them
        silent = session.declare_queryable(keys.fcu_cmd_land, held.append)
        stop = threading.Event()

        def serve() -> None:
            while not stop.is_set():
                if wake.wait(0.05):
                    wake.clear()
                    server.serve_pending()

        worker = threading.Thread(target=serve, daemon=True)
        worker.start()
        print("READY", flush=True)
        for line in sys.stdin:
            cmd = line.split()
            if not cmd or cmd[0] == "quit":
                break
            if cmd[0] == "pub":
                wait_matched(pub, 20.0, "the test's mocap subscriber")
                wait_matched(raw, 20.0, "the test's mocap subscriber (raw publisher)")
                for i in range(int(cmd[1])):
                    pub.put(MocapSample(t_us=1000 * i, seq=i, pos_enu_m=(float(i), 0.0, 1.0), vel_enu_mps=(0.0, 0.0, 0.0),
                                        q_enu_flu_wxyz=(1.0, 0.0, 0.0, 0.0), valid=True))
                raw.put(b"\x00garbage")
                print("PUBLISHED", flush=True)
        stop.set()
        worker.join()
        server.undeclare()
        silent.undeclare()
        held.clear()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
