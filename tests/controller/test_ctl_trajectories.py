"""Reference trajectories: the paper's formulas exactly, derivatives, messages."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bridge.msgs.types import ReferenceKind, ReferenceTrajectory
from controller.errors import TrajectoryError
from controller.trajectories import Figure8, Hold, MinJerk, Spiral, from_message


def test_figure8_is_the_papers_formula():
    tr = Figure8()
    for t in (0.0, 1.3, 7.5, 19.9, 33.0, 41.7):
        p = tr.sample(t).pos_enu_m
        assert p[0] == pytest.approx(0.5 * math.sin(math.pi / 10 * t), abs=1e-15)
        assert p[1] == pytest.approx(math.sin(math.pi / 20 * t + math.pi), abs=1e-15)
        assert p[2] == pytest.approx(0.65 + 0.1 * math.sin(math.pi / 20 * t + math.pi), abs=1e-15)


def test_spiral_is_the_papers_formula():
    tr = Spiral()
    for t in (0.0, 2.2, 9.0, 27.5, 55.0):
        p = tr.sample(t).pos_enu_m
        r = (t + 5) / 80
        assert p[0] == pytest.approx(r * math.sin(math.pi / 20 * t + math.pi / 4), abs=1e-15)
        assert p[1] == pytest.approx(r * math.cos(math.pi / 20 * t + math.pi / 4), abs=1e-15)
        assert p[2] == pytest.approx(0.65 + 0.1 * math.sin(math.pi / 10 * t + math.pi / 2), abs=1e-15)


@pytest.mark.parametrize(
    "traj",
    [Figure8((1.0, -2.0, 0.3)), Spiral((0.5, 0.5, 0.0)), MinJerk((0.0, 0.0, 0.3), (1.0, 0.5, 0.8), 6.0, t0_s=1.0)],
    ids=["figure8", "spiral", "min_jerk"],
)
def test_derivatives_match_finite_differences(traj):
    h = 1e-5
    for t in np.linspace(1.2, 6.8, 23):
        s = traj.sample(t)
        sp, sm = traj.sample(t + h), traj.sample(t - h)
        for hi, lo, d in (
            (sp.pos_enu_m, sm.pos_enu_m, s.vel_enu_mps),
            (sp.vel_enu_mps, sm.vel_enu_mps, s.acc_enu_mps2),
            (sp.acc_enu_mps2, sm.acc_enu_mps2, s.jerk_enu_mps3),
        ):
            fd = (np.array(hi) - np.array(lo)) / (2 * h)
            assert np.max(np.abs(fd - np.array(d))) < 1e-6


def test_min_jerk_starts_and_ends_at_rest():
    tr = MinJerk((0.0, 0.0, 0.3), (1.0, 0.5, 0.8), 5.0, t0_s=2.0)
    for t, p in ((1.0, (0.0, 0.0, 0.3)), (2.0, (0.0, 0.0, 0.3)), (7.0, (1.0, 0.5, 0.8)), (9.0, (1.0, 0.5, 0.8))):
        s = tr.sample(t)
        assert np.allclose(s.pos_enu_m, p, atol=1e-15)
        assert np.allclose(s.vel_enu_mps, 0.0, atol=1e-15) and np.allclose(s.acc_enu_mps2, 0.0, atol=1e-15)
    mid = tr.sample(4.5)
    assert np.allclose(mid.pos_enu_m, (0.5, 0.25, 0.55))


def test_before_t0_the_reference_holds_its_start_point():
    tr = Figure8((1.0, 2.0, 0.0), t0_s=10.0)
    s = tr.sample(3.0)
    assert s.pos_enu_m == tr.sample(10.0).pos_enu_m and s.vel_enu_mps == (0.0, 0.0, 0.0)


def _msg(kind, **kw) -> ReferenceTrajectory:
    base = {"t_us": 0, "seq": 0, "kind": kind, "t0_us": 2_000_000, "origin_enu_m": (1.0, -1.0, 0.2)}
    base.update(kw)
    return ReferenceTrajectory(**base)


def test_from_message_evaluates_each_kind():
    t = 7.25
    f8 = from_message(_msg(ReferenceKind.FIGURE8, yaw_enu_rad=0.4)).sample(t)
    paper = Figure8().sample(t - 2.0)
    assert np.allclose(f8.pos_enu_m, np.array(paper.pos_enu_m) + (1.0, -1.0, 0.2), atol=1e-15)
    assert f8.yaw_enu_rad == 0.4
    sp = from_message(_msg(ReferenceKind.SPIRAL)).sample(t)
    assert np.allclose(sp.pos_enu_m, np.array(Spiral().sample(t - 2.0).pos_enu_m) + (1.0, -1.0, 0.2), atol=1e-15)
    hold = from_message(_msg(ReferenceKind.HOLD)).sample(t)
    assert hold.pos_enu_m == (1.0, -1.0, 0.2) and hold.vel_enu_mps == (0.0, 0.0, 0.0)
    mj = from_message(_msg(ReferenceKind.MIN_JERK, target_enu_m=(2.0, 0.0, 1.0), duration_s=4.0))
    assert np.allclose(mj.sample(6.0).pos_enu_m, (2.0, 0.0, 1.0)) and np.allclose(mj.sample(2.0).pos_enu_m, (1.0, -1.0, 0.2))


def test_bad_messages_are_typed_errors():
    with pytest.raises(TrajectoryError):
        from_message(_msg(ReferenceKind.MIN_JERK, target_enu_m=(2.0, 0.0, 1.0), duration_s=0.0))
    with pytest.raises(TrajectoryError):
        from_message(_msg(ReferenceKind.FIGURE8, origin_enu_m=(math.nan, 0.0, 0.0)))
    with pytest.raises(TrajectoryError):
        Hold((0.0, 0.0, math.inf))
