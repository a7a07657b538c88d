"""SC resolved-rate control with the sign latch (SPEC §4.1), unit level."""

from __future__ import annotations

import math

import numpy as np
import pytest

from server.control.config import sizes_of
from server.control.gamepad import InputConfig
from server.control.model import HOME, ArmParams, arm_kin, j_mul
from server.control.sc import SCConfig, SCState, sc_step

P = ArmParams()
RNG = np.random.default_rng(7)


SZ = sizes_of(ArmParams().chain, InputConfig().speed)  # the shipped arm's, at full stick


def _tip(kin, out):
    return np.array(j_mul(kin, out.dq1, out.dq2))


@pytest.mark.parametrize("mode", ["constant", "tracking"])
def test_tip_moves_exactly_along_sigma_sgn_det_u(mode):
    cfg = SCConfig(b_mode=mode)
    for _ in range(200):
        q1, q2 = RNG.uniform(-np.pi, np.pi, 2)
        v = RNG.normal(size=2) * 0.05
        kin = arm_kin(P.geometry, q1, q2)
        out, _ = sc_step(cfg.params(), SZ, True, SCState(), kin, *v)
        tip = _tip(kin, out)
        expected = out.sigma * np.sign(kin.det) * v / np.linalg.norm(v)
        assert np.allclose(tip / np.linalg.norm(tip), expected, atol=1e-9)
        assert np.linalg.norm(tip) == pytest.approx(
            abs(kin.det)
            * (
                cfg.b0 * np.linalg.norm(v)
                if mode == "constant"
                else np.linalg.norm(tip) / abs(kin.det)
            )
        )


def test_constant_b_tip_speed_is_b0_nu_det():
    cfg = SCConfig(b0=100.0)
    kin = arm_kin(P.geometry, 0.3, math.radians(60))
    out, _ = sc_step(cfg.params(), SZ, True, SCState(), kin, 0.03, 0.04)
    assert np.linalg.norm(_tip(kin, out)) == pytest.approx(100.0 * 0.05 * abs(kin.det))


def test_tracking_b_follows_command_speed_away_from_singularities_and_caps_near_them():
    cfg = SCConfig(b_mode="tracking", dq_cap=3.0)
    kin = arm_kin(P.geometry, 0.3, math.radians(90))
    out, _ = sc_step(cfg.params(), SZ, True, SCState(), kin, 0.0, 0.05)
    assert np.linalg.norm(_tip(kin, out)) == pytest.approx(0.05)
    near = arm_kin(P.geometry, HOME[0], math.radians(0.5))
    out, _ = sc_step(cfg.params(), SZ, True, SCState(), near, 0.0, 0.05)
    assert max(abs(out.dq1), abs(out.dq2)) == pytest.approx(3.0 * 0.05 / SZ.nu_max)  # half stick
    tip = _tip(near, out)
    assert abs(tip[0]) < 1e-12 and tip[1] > 0  # direction kept by the cap


def test_home_is_singular_and_sgn0_keeps_initial_sigma_so_the_arm_can_leave():
    kin = arm_kin(P.geometry, *HOME)
    out, _st = sc_step(
        SCConfig().params(), SZ, True, SCState(), kin, 0.0, -0.05
    )  # pull back along -y
    assert kin.det == 0.0 and out.sigma == 1
    assert abs(out.dq2) > 0.1  # self-motion out of the singularity
    assert not out.stalled and not out.mismatch


def test_command_in_range_of_singular_j_stalls_and_says_so():
    kin = arm_kin(P.geometry, *HOME)  # stretched along +y: J's range is the x direction
    out, _ = sc_step(SCConfig().params(), SZ, True, SCState(), kin, 0.05, 0.0)
    assert (
        out.stalled
        and out.dq1 == pytest.approx(0.0, abs=1e-12)
        and out.dq2 == pytest.approx(0.0, abs=1e-12)
    )


def test_sign_is_latched_for_the_command_and_released_by_interruption():
    cfg = SCConfig()
    st = SCState()
    pos = arm_kin(P.geometry, 1.0, 0.2)
    neg = arm_kin(P.geometry, 1.0, -0.2)
    out, st = sc_step(cfg.params(), SZ, True, st, pos, 0.0, 0.05)
    assert out.sigma == 1 and out.latched
    out, st = sc_step(cfg.params(), SZ, True, st, neg, 0.0, 0.05)  # crossed θ2 = 0 while commanding
    assert out.sigma == 1 and out.mismatch  # held: the tip now moves against the command
    out, st = sc_step(cfg.params(), SZ, True, st, neg, 0.0, 0.0)  # stick released
    assert out.sigma == -1 and not out.latched and not out.mismatch
    out, st = sc_step(cfg.params(), SZ, True, st, neg, 0.0, 0.05)
    assert out.sigma == -1 and not out.mismatch


def test_without_latch_sigma_follows_det_every_tick():
    st = SCState()
    out, st = sc_step(SCConfig().params(), SZ, False, st, arm_kin(P.geometry, 1.0, 0.2), 0.0, 0.05)
    assert out.sigma == 1
    out, st = sc_step(SCConfig().params(), SZ, False, st, arm_kin(P.geometry, 1.0, -0.2), 0.0, 0.05)
    assert out.sigma == -1 and not out.mismatch and not out.latched


@pytest.mark.parametrize("push", [0.02, 0.5, 1.0])
def test_the_tracking_cap_scales_with_the_stick_at_a_singularity(push):
    """SPEC §4.1: at the stretched home a push of `push` of full stick commands at most
    that share of dq_cap (before: 1.38 rad/s for a 2 % push)."""
    cfg = SCConfig(b_mode="tracking")
    kin = arm_kin(P.geometry, *HOME)
    out, _ = sc_step(cfg.params(), SZ, True, SCState(), kin, 0.0, -push * SZ.nu_max)
    peak = max(abs(out.dq1), abs(out.dq2))
    assert peak == pytest.approx(push * cfg.dq_cap, rel=1e-9)  # the cap, reached exactly


@pytest.mark.parametrize("theta2", [1e-17, -1e-17, -3e-15, 2e-15])
def test_a_det_below_roundoff_is_exactly_zero_so_sigma_stays_plus_one(theta2):
    """However home was reached (a homing that stops within tolerance, a float rounding
    either way), |det J| below 1e-12 of its largest counts as 0: σ keeps +1."""
    kin = arm_kin(P.geometry, HOME[0], theta2)
    assert 0.0 < abs(kin.det) < SZ.det_zero
    out, st = sc_step(SCConfig().params(), SZ, True, SCState(), kin, 0.0, -0.05)
    assert out.sigma == 1 and not out.mismatch and st.sigma == 1
    out, st = sc_step(SCConfig().params(), SZ, True, SCState(), kin, 0.0, 0.0)  # released
    assert out.sigma == 1
