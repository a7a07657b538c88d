"""Vibration suppression laws (SPEC §4.3), unit level."""

from __future__ import annotations

import pytest

from server.control import model as am
from server.control.reactionless import pinv_row
from server.control.vibration import OFF, VSConfig, soft_deadband, vs_step

P = am.ArmParams()
KIN = am.arm_kin(P.geometry, 1.2, 0.6)
PINV = pinv_row(KIN, 0.01)
H_B, DT = 2.37, 0.001


def _coupling(d1, d2):
    return KIN.hbm1 * d1 + KIN.hbm2 * d2


def test_momentum_law_sets_coupling_momentum_to_hb_gb_x_after_the_ramp():
    cfg = VSConfig(gain=21.8, ramp_s=0.1, deadband=5e-6)
    st = OFF
    x = 1e-3
    ls = []
    for _ in range(200):
        d1, d2, st = vs_step(cfg.params(), st, PINV, H_B, x, 0.0, DT)
        ls.append(_coupling(d1, d2))
    assert ls[0] == pytest.approx(0.0)  # engaged from zero gain
    assert ls[50] == pytest.approx(H_B * 21.8 * 0.5 * (x - 5e-6), rel=1e-9)  # half way
    assert ls[-1] == pytest.approx(H_B * 21.8 * (x - 5e-6), rel=1e-12)


def test_momentum_law_is_still_inside_the_deadband():
    cfg = VSConfig(gain=21.3, ramp_s=0.0)
    d1, d2, _ = vs_step(cfg.params(), OFF, PINV, H_B, 4e-6, 0.0, DT)
    assert (d1, d2) == (0.0, 0.0)
    assert soft_deadband(-3e-5, 1e-5) == pytest.approx(-2e-5)


def test_paper_law_integrates_an_acceleration_command():
    cfg = VSConfig(law="paper", ramp_s=0.0, gain=20.0)
    st = OFF
    for _ in range(100):
        d1, d2, st = vs_step(cfg.params(), st, PINV, H_B, 0.0, 0.01, DT)
    # θ̈ = H⁺ H_b G ẋ for 0.1 s → H·θ̇ = H_b G ẋ · 0.1
    assert _coupling(d1, d2) == pytest.approx(H_B * 20.0 * 0.01 * 0.1, rel=1e-9)
    # the paper law keeps its velocity when ẋ goes to zero: that is the drift
    d1b, d2b, _ = vs_step(cfg.params(), st, PINV, H_B, 0.0, 0.0, DT)
    assert (d1b, d2b) == pytest.approx((d1, d2))
