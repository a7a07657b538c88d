"""The limit shaper (SPEC §2.4): one factor for all joints, every event reported."""

from __future__ import annotations

import math

import numpy as np
import pytest

from server.control.limits import (
    LIMIT_ACCEL,
    LIMIT_DIRECTION,
    LIMIT_POSITION,
    LIMIT_SPEED,
    LimitConfig,
    Shaped,
    as_slots,
    limit_params,
    shape,
    stop,
)

DT = 0.001
MID = (1.0, 0.5, 1.0, 0.5)


def _four(out: Shaped) -> Shaped:
    """The joint slots' result for a 2-link model (u1 u2 l1 l2; its u3 slot stays 0)."""
    d = out.dq
    assert d[2] == 0.0
    return Shaped((d[0], d[1], d[3], d[4]), out.scale, out.flags)


class LimitShaper:
    """The pure shaper with its one piece of state (the previous command) kept; joints
    as a 2-link model has them (u1 u2 l1 l2)."""

    def __init__(self, cfg: LimitConfig, dt: float, prev=(0.0,) * 4) -> None:
        self.p = limit_params(cfg, dt)
        self.prev = as_slots(tuple(float(x) for x in prev))

    def shape(self, q, des):
        out = shape(self.p, self.prev, as_slots(tuple(map(float, q))),
                    as_slots(tuple(map(float, des))))  # fmt: skip
        self.prev = out.dq
        return _four(out)

    def stop(self):
        out = stop()
        self.prev = out.dq
        return _four(out)


def test_a_third_joint_is_scaled_with_the_others_and_stops_at_its_limit():
    """The redundant arm's u3 slot: the same factor, and joint 2's range."""
    p = limit_params(LimitConfig(), DT)
    q = (1.0, 0.5, 0.0, 1.0, 0.5)
    out = shape(p, (3.0, -1.5, 3.0, 0.75, 0.0), q, (6.0, -3.0, 6.0, 1.5, 0.0))
    assert out.flags == LIMIT_SPEED and out.dq == (3.0, -1.5, 3.0, 0.75, 0.0)
    hi = math.radians(175.0)
    near = (1.0, 0.5, hi - 1e-4, 1.0, 0.5)
    out = shape(p, (0.0, 0.0, 1.0, 0.0, 0.0), near, (0.0, 0.0, 1.0, 0.0, 0.0))
    assert out.flags & LIMIT_POSITION and near[2] + out.dq[2] * DT <= hi + 1e-12


def _settled(des):
    """A shaper that has ramped up to `des` already (no accel limit in play)."""
    return LimitShaper(LimitConfig(), DT, des)


def test_speed_limit_scales_all_joints_by_one_factor():
    des = (6.0, -3.0, 1.5, 0.0)
    s = _settled(np.array(des) * 0.5)
    out = s.shape(MID, des)
    assert out.flags & LIMIT_SPEED
    assert out.dq == pytest.approx((3.0, -1.5, 0.75, 0.0))
    assert out.scale == pytest.approx(0.5)


def test_acceleration_limit_ramps_uniformly_from_rest():
    s = LimitShaper(LimitConfig(), DT)
    des = (2.0, -1.0, 0.5, 0.0)
    out = [s.shape(MID, des) for _ in range(100)]
    first = out[0]
    assert first.flags & LIMIT_ACCEL and not first.flags & LIMIT_DIRECTION
    assert max(abs(x) for x in first.dq) == pytest.approx(30.0 * DT)
    ratios = np.array(first.dq[:3]) / np.array(des[:3])
    assert np.allclose(ratios, ratios[0])  # same direction
    steps = np.diff(np.array([o.dq for o in out]), axis=0)
    assert np.max(np.abs(steps)) <= 30.0 * DT + 1e-12
    assert out[-1].dq == pytest.approx(des)  # reached after 2 / 30 s ≈ 67 ticks


def test_release_decelerates_along_the_previous_command_within_the_limit():
    s = _settled((2.0, -1.0, 0.0, 0.0))
    out = [s.shape(MID, (0.0, 0.0, 0.0, 0.0)) for _ in range(80)]
    dq = np.array([o.dq for o in out])
    assert np.max(np.abs(np.diff(dq, axis=0))) <= 30.0 * DT + 1e-12
    assert np.allclose(dq[:, 0], -2.0 * dq[:, 1])  # direction kept while stopping
    assert dq[-1].tolist() == [0.0, 0.0, 0.0, 0.0]
    assert out[0].flags == LIMIT_ACCEL


def test_direction_jump_is_reported_and_stays_within_acceleration_limit():
    s = _settled((2.0, 0.0, 0.0, 0.0))
    out = s.shape(MID, (0.0, 2.0, 0.0, 0.0))
    assert out.flags & LIMIT_DIRECTION
    step = max(abs(a - b) for a, b in zip(out.dq, (2.0, 0.0, 0.0, 0.0), strict=True))
    assert step <= 0.03 + 1e-12


def test_position_limit_slows_down_then_stops_all_joints():
    cfg = LimitConfig()
    hi = math.radians(cfg.q2_max_deg)
    des = (0.5, 1.0, 0.0, 0.0)
    far = _settled(des).shape((1.0, hi - 0.5, 1.0, 0.0), des)
    assert far.flags == 0 and far.dq == des
    # just above the discrete braking curve 0.01 rad from the stop: slowed onto it
    near = _settled((0.39, 0.78, 0.0, 0.0)).shape((1.0, hi - 0.01, 1.0, 0.0), des)
    assert near.flags & LIMIT_POSITION
    assert near.dq[1] == pytest.approx(30 * (math.sqrt(0.25e-6 + 2 * 0.01 / 30) - 0.5e-3))
    assert near.dq[0] / near.dq[1] == pytest.approx(0.5)  # other joints scaled alike
    at = _settled((0.0, 0.0, 0.0, 0.0)).shape((1.0, hi, 1.0, 0.0), des)
    assert at.dq == (0.0, 0.0, 0.0, 0.0) and at.flags & LIMIT_POSITION
    # moving away from the limit is free
    away = _settled((0.0, -1.0, 0.0, 0.0)).shape((1.0, hi, 1.0, 0.0), (0.0, -1.0, 0.0, 0.0))
    assert away.dq == (0.0, -1.0, 0.0, 0.0) and away.flags == 0


def test_driving_into_a_limit_never_passes_it():
    cfg = LimitConfig()
    s = LimitShaper(cfg, DT)
    q = [1.0, 2.5, 1.0, 0.0]
    for _ in range(3000):
        out = s.shape(tuple(q), (0.0, 3.0, 0.0, 0.0))
        q[1] += out.dq[1] * DT
    assert q[1] <= math.radians(cfg.q2_max_deg) + 1e-9
    assert q[1] > math.radians(cfg.q2_max_deg) - 1e-3


def test_emergency_stop_is_immediate():
    s = _settled((3.0, 3.0, 3.0, 3.0))
    assert s.stop().dq == (0.0, 0.0, 0.0, 0.0)
    assert s.prev == (0.0,) * 5


def test_limit_configuration_is_validated():
    with pytest.raises(ValueError, match="q1_min_deg"):
        LimitConfig(q1_min_deg=10.0, q1_max_deg=5.0)
    with pytest.raises(ValueError):
        LimitConfig(dq_max=float("inf"))
