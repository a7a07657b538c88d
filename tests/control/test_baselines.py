"""Inverse-Jacobian and DLS baselines (SPEC §4.1), unit level."""

from __future__ import annotations

import math

import numpy as np
import pytest

from server.control.dls import DLSConfig, dls_step
from server.control.jinv import JInvConfig, jinv_step
from server.control.model import HOME, ArmParams, arm_kin, j_mul

P = ArmParams()


def _tip(kin, out):
    return np.array(j_mul(kin, out.dq1, out.dq2))


def test_jinv_is_exact_away_from_singularities():
    kin = arm_kin(P.geometry, 0.4, math.radians(80))
    out = jinv_step(JInvConfig().params(), kin, 0.02, -0.03)
    assert _tip(kin, out) == pytest.approx([0.02, -0.03])


def test_jinv_clamps_joints_one_by_one_near_singularity_and_loses_direction():
    kin = arm_kin(P.geometry, HOME[0], math.radians(1.0))
    out = jinv_step(JInvConfig(dq_clamp=3.0).params(), kin, 0.03, 0.03)
    assert max(abs(out.dq1), abs(out.dq2)) == pytest.approx(3.0)
    tip = _tip(kin, out)
    angle = math.degrees(math.acos(np.dot(tip, [1, 1]) / (np.linalg.norm(tip) * math.sqrt(2))))
    assert angle > 10.0


def test_jinv_stalls_exactly_at_singularity():
    out = jinv_step(JInvConfig().params(), arm_kin(P.geometry, *HOME), 0.0, -0.05)
    assert out.stalled and (out.dq1, out.dq2) == (0.0, 0.0)


def test_dls_is_undamped_away_from_singularities():
    kin = arm_kin(P.geometry, 0.4, math.radians(80))
    out = dls_step(DLSConfig().params(), kin, 0.02, -0.03)
    assert _tip(kin, out) == pytest.approx([0.02, -0.03], rel=1e-9)


def test_dls_slows_down_and_deviates_near_singularity_but_stays_finite():
    cfg = DLSConfig()
    kin = arm_kin(P.geometry, HOME[0], math.radians(2.0))
    out = dls_step(cfg.params(), kin, 0.03, 0.03)
    tip = _tip(kin, out)
    # damping keeps the part of the command in the range of J and drops the rest
    assert np.linalg.norm(tip) < 0.8 * math.hypot(0.03, 0.03)  # slows down
    angle = math.degrees(math.acos(np.dot(tip, [1, 1]) / (np.linalg.norm(tip) * math.sqrt(2))))
    assert angle > 5.0  # deviates
    at = dls_step(cfg.params(), arm_kin(P.geometry, *HOME), 0.03, 0.03)
    assert math.isfinite(at.dq1) and math.isfinite(at.dq2)
