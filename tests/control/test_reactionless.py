"""Reaction null space, compensation and mirroring (SPEC §4.2), unit level."""

from __future__ import annotations

import math

import numpy as np
import pytest

from server.control import model as am
from server.control.reactionless import RNSConfig, compensate, pinv_row, project_rns
from server.control.symmetric import mirror, mirrored_posture

P = am.ArmParams()
RNG = np.random.default_rng(3)


def _coupling(kin, d1, d2):
    return kin.hbm1 * d1 + kin.hbm2 * d2


def test_projection_removes_the_coupling_momentum_and_is_idempotent():
    for q1, q2, d1, d2 in RNG.uniform(-3, 3, size=(200, 4)):
        kin = am.arm_kin(P.geometry, q1, q2)
        n1, n2 = project_rns(kin, d1, d2)
        assert _coupling(kin, n1, n2) == pytest.approx(0.0, abs=1e-14)
        assert project_rns(kin, n1, n2) == pytest.approx((n1, n2), abs=1e-14)


def test_single_arm_reactionless_keeps_the_centre_of_mass_x_fixed():
    q = np.array([math.pi / 2, 0.0])
    moment0 = am.mass_moment_x(P, q)

    def f(qq):
        return np.array(project_rns(am.arm_kin(P.geometry, *qq), 1.0, -0.5))

    for _ in range(2000):  # integrate a projected motion for 2 s (midpoint rule)
        q = q + 1e-3 * f(q + 0.5e-3 * f(q))
    assert abs(am.mass_moment_x(P, q) - moment0) < 1e-6
    assert np.linalg.norm(q - [math.pi / 2, 0.0]) > 0.3  # it did move


def test_compensation_cancels_the_other_arms_momentum_exactly():
    cfg = RNSConfig()
    for q1, q2, L in RNG.uniform(-3, 3, size=(200, 3)):
        kin = am.arm_kin(P.geometry, q1, q2)
        if math.hypot(kin.hbm1, kin.hbm2) < cfg.h_min:
            continue
        for drift in (False, True):
            d1, d2, sing = compensate(cfg.params(), kin, q1, q2, 0.01 * L, drift)
            assert not sing
            assert _coupling(kin, d1, d2) == pytest.approx(-0.01 * L, abs=1e-12)


def test_drift_toward_home_is_reactionless_and_goes_home():
    cfg = RNSConfig(home_gain=2.0)
    q = np.array([2.0, -0.7])
    for _ in range(5000):
        kin = am.arm_kin(P.geometry, *q)
        d1, d2, _ = compensate(cfg.params(), kin, q[0], q[1], 0.0, True)
        assert _coupling(kin, d1, d2) == pytest.approx(0.0, abs=1e-12)
        q = q + 1e-3 * np.array([d1, d2])
    before = np.linalg.norm(np.array([2.0, -0.7]) - am.HOME)
    assert np.linalg.norm(q - am.HOME) < 0.5 * before


def test_algorithmic_singularity_is_damped_and_reported():
    cfg = RNSConfig()
    kin = am.arm_kin(P.geometry, 0.0, 0.0)  # stretched along +x: H_bm = 0
    assert (kin.hbm1, kin.hbm2) == pytest.approx((0.0, 0.0), abs=1e-15)
    d1, d2, sing = compensate(cfg.params(), kin, 0.0, 0.0, 0.02, False)
    assert sing and math.isfinite(d1) and math.isfinite(d2)
    assert max(abs(d1), abs(d2)) < 1e-9  # no blow-up: nothing to push with
    near = am.arm_kin(P.geometry, 0.05, 0.0)
    d1, d2, sing = compensate(cfg.params(), near, 0.05, 0.0, 0.02, False)
    assert sing and max(abs(d1), abs(d2)) < 0.02 / cfg.h_min
    assert pinv_row(am.arm_kin(P.geometry, *am.HOME), cfg.h_min).singular is False


def test_mirrored_arms_have_opposite_coupling_momenta():
    for q1, q2, d1, d2 in RNG.uniform(-3, 3, size=(100, 4)):
        m1, m2 = mirrored_posture(q1, q2)
        e1, e2 = mirror(d1, d2)
        lu = am.coupling_momentum(P, (q1, q2), (d1, d2))
        ll = am.coupling_momentum(P, (m1, m2), (e1, e2))
        assert lu + ll == pytest.approx(0.0, abs=1e-14)
