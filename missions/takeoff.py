"""The smallest mission: take off, hover under the controller under test, land.

1. connect, arm, take off (AUTO.TAKEOFF) to mission.takeoff_altitude_m;
2. hold that point with the controller in OFFBOARD for mission.tracking_window_s[1] s;
3. land (AUTO.LAND) and wait until disarmed.

Hover metrics cover the last (window end − window start) seconds of the hold.
"""

from __future__ import annotations

from bridge.msgs import ReferenceKind
from controller.trajectories import Trajectory, from_message
from missions.library import Vehicle
from missions.results import TrackingMetrics
from missions.tracking import land, metrics_from_history, reference, take_off_and_engage
from uam.config import UamConfig


def fly_takeoff(v: Vehicle, cfg: UamConfig) -> tuple[TrackingMetrics, Trajectory]:
    m = cfg.mission
    here = take_off_and_engage(v, cfg)
    ref = reference(ReferenceKind.HOLD, v.t_us, here)
    v.send_reference(ref)
    t0 = v.now_s
    hold_s = m.tracking_window_s[1]
    v.recording = True
    v.hold_for(hold_s)
    v.recording = False
    land(v, cfg)
    start = t0 + hold_s - (m.tracking_window_s[1] - m.tracking_window_s[0])
    trajectory = from_message(ref)
    return metrics_from_history(v, trajectory, (start, t0 + hold_s)), trajectory
