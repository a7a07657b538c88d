"""The redundant arm (SPEC §2.6, §4.5): its model against MuJoCo, the identities its
controllers rest on, the singularity kinds, the latch through an algorithmic crossing."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from server.control import model as am
from server.control.config import sizes_of
from server.control.controller import ControlConfig, Controller
from server.control.dls import DLSConfig
from server.control.gamepad import InputConfig, OperatorCommand
from server.control.modelcheck import analytic_model, chain_from_model, check_model
from server.control.modes import PRESETS_3
from server.control.redundant import (
    SING_ALGORITHMIC,
    SING_KINEMATIC,
    SING_NONE,
    RedundantConfig,
    pinv_step,
    sc_e_step,
    self_motion,
    singularity,
)
from server.control.sc import SCState
from server.control.tick import N_COLUMNS, tick
from server.errors import PlantError
from server.plant.sim import REDUNDANT_MODEL, SimConfig, SimPlant, load_model
from server.signals import REDUNDANT_COLUMNS, ROW_COLUMNS

CH = am.redundant_chain()
# The 3-link arm's parameters as the tick reads them (alg_eps derived from the model)
P = Controller(ControlConfig(links_u=3, **PRESETS_3["redundant-reactionless"]), 0.001,
               am.AnalyticModel(upper=am.redundant_chain())).params.redundant  # fmt: skip
SZ3 = sizes_of(am.redundant_chain(), InputConfig().speed)
RNG = np.random.default_rng(7)
POSTURES = RNG.uniform([-0.3, -3.0, -3.0], [3.4, 3.0, 3.0], size=(40, 3))
C = {n: i for i, n in enumerate(ROW_COLUMNS)}


def _kin(q) -> am.Arm3Kin:
    return am.arm3_kin(CH.geometry, *map(float, q))


@pytest.fixture(scope="module")
def mj():
    m = load_model(REDUNDANT_MODEL)
    return m, mujoco.MjData(m)


def test_the_model_file_is_spec_2_6(mj):
    m, _ = mj
    assert m.body_subtreemass[m.body("base").id] == pytest.approx(2.68)
    assert m.body_subtreemass[m.body("u_link1").id] == pytest.approx(0.74)
    assert m.body_subtreemass[m.body("l_link1").id] == pytest.approx(0.43)
    built = chain_from_model(m, "u")  # from the file's parameters: §2.6
    np.testing.assert_allclose(built.geometry, CH.geometry, rtol=1e-12)
    assert analytic_model(m).plant.H_b == pytest.approx(2.68)
    check_model(REDUNDANT_MODEL)  # the start-up check passes


@pytest.mark.parametrize("q", POSTURES[:12], ids=[f"posture{i}" for i in range(12)])
def test_fk_jacobian_and_h_bm_match_mujoco(mj, q):
    m, d = mj
    d.qpos[:] = (0.003, *q, 0.4, -0.7)
    mujoco.mj_forward(m, d)
    full = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, full)
    np.testing.assert_allclose(full[0, 1:4], am.chain_h_bm(CH, q), atol=1e-7)
    sid = m.site("u_tip").id
    base = d.xpos[m.body("base").id]
    np.testing.assert_allclose(d.site_xpos[sid][:2] - base[:2], am.chain_fk(CH, q), atol=1e-12)
    jacp = np.zeros((3, m.nv))
    mujoco.mj_jacSite(m, d, jacp, None, sid)
    np.testing.assert_allclose(jacp[:2, 1:4], am.chain_jacobian(CH, q), atol=1e-12)
    k = _kin(q)  # the compiled twin
    np.testing.assert_allclose((k.x, k.y), am.chain_fk(CH, q), atol=1e-15)
    np.testing.assert_allclose((k.h1, k.h2, k.h3), am.chain_h_bm(CH, q), atol=1e-15)
    assert k.det_e == pytest.approx(np.linalg.det(am.extended_jacobian(CH, q)), abs=1e-15)


def test_an_edited_file_whose_arm_disagrees_is_refused_naming_it(tmp_path):
    text = REDUNDANT_MODEL.read_text().replace(
        '<body name="u_link3" pos="0.1 0 0">', '<body name="u_link3" pos="0.1 0.02 0">'
    )
    bad = tmp_path / "bent.xml"
    bad.write_text(text)
    with pytest.raises(PlantError, match="upper arm's"):
        check_model(bad)


def _singular_postures() -> list[tuple[float, float, float]]:
    """Constructed: the stretched home (kinematic), and an algorithmic one found by
    bisection on det J_e along q3 at q = (π/2, 0.5, q3) (full rank there)."""
    f = lambda q3: _kin((math.pi / 2, 0.5, q3)).det_e  # noqa: E731
    a, b = 0.2, 0.9
    assert np.sign(f(a)) != np.sign(f(b))
    for _ in range(200):
        mid = 0.5 * (a + b)
        a, b = (mid, b) if np.sign(f(mid)) == np.sign(f(a)) else (a, mid)
    return [(math.pi / 2, 0.0, 0.0), (math.pi / 2, 0.5, 0.5 * (a + b))]


@pytest.mark.parametrize("q", [*POSTURES[:20], *_singular_postures()])
def test_the_identities_of_sc_e_hold_at_random_and_singular_postures(q):
    k = _kin(q)
    Je = am.extended_jacobian(CH, q)
    J, h = Je[:2], Je[2]
    n = np.array((k.n1, k.n2, k.n3))
    scale = 1.0 + abs(k.det_e)
    for u in ((1.0, 0.0), (0.6, -0.8)):
        a = np.array(am.adj_e_mul(k, *u))
        # J adj(J_e)[u; 0] = det(J_e) u, and H_bm adj(J_e)[u; 0] = 0
        np.testing.assert_allclose(J @ a, k.det_e * np.array(u), atol=1e-15 * scale)
        assert abs(h @ a) < 1e-16
        out, _ = sc_e_step(P, SZ3, True, SCState(), k, 0.05 * u[0], 0.05 * u[1])
        dq = np.array((out.out.dq1, out.out.dq2, out.dq3))
        assert abs(h @ dq) <= 1e-14 * max(1.0, np.abs(dq).max())  # no reaction, ever
        assert np.all(np.isfinite(dq)) and np.abs(dq).max() <= P.dq_cap + 1e-12
    np.testing.assert_allclose(J @ n, 0.0, atol=1e-16)  # the self-motion moves no tip
    assert h @ n == pytest.approx(k.det_e, abs=1e-18)
    s = np.array(self_motion(P, k, 0.1))
    np.testing.assert_allclose(J @ s, 0.0, atol=1e-14)
    assert h @ s == pytest.approx(0.1 * k.det_e**2 / (k.det_e**2 + P.eps**2), rel=1e-9, abs=1e-15)


def test_the_singularities_are_told_apart():
    home, alg = _singular_postures()
    assert singularity(P, _kin(home)) == SING_KINEMATIC
    assert _kin(home).manip < 1e-12
    assert singularity(P, _kin(alg)) == SING_ALGORITHMIC
    assert _kin(alg).manip > 5e-3 and abs(_kin(alg).det_e) < 1e-15  # J full rank, J_e not
    assert singularity(P, _kin((math.pi / 2, math.pi / 2, -math.pi / 2))) == SING_NONE


def test_tracking_sc_e_moves_the_tip_along_the_command_at_its_speed():
    k = _kin((math.pi / 2, math.pi / 2, -math.pi / 2))
    out, st = sc_e_step(P, SZ3, True, SCState(), k, 0.03, -0.04)
    v = am.chain_jacobian(CH, (math.pi / 2, math.pi / 2, -math.pi / 2)) @ (
        out.out.dq1, out.out.dq2, out.dq3)  # fmt: skip
    np.testing.assert_allclose(v, (0.03, -0.04), rtol=1e-9)  # σ sgn det = +1 here
    assert st.engaged and not out.out.mismatch


def test_constant_b_gives_tip_speed_b0_nu_det_je():
    p = P._replace(b_mode=0)  # constant
    q = (1.2, 1.0, -0.5)
    k = _kin(q)
    out, _ = sc_e_step(p, SZ3, True, SCState(), k, 0.0, 0.02)
    v = am.chain_jacobian(CH, q) @ (out.out.dq1, out.out.dq2, out.dq3)
    assert np.linalg.norm(v) == pytest.approx(p.b0 * 0.02 * abs(k.det_e), rel=1e-9)
    assert v[0] == pytest.approx(0.0, abs=1e-15) and np.sign(v[1]) == np.sign(k.det_e)


def test_pinv_follows_the_tip_and_pushes_the_base():
    q = (1.2, 1.0, -0.5)
    k = _kin(q)
    r = pinv_step(P, k, 0.05, 0.0)
    dq = np.array((r.out.dq1, r.out.dq2, r.dq3))
    np.testing.assert_allclose(am.chain_jacobian(CH, q) @ dq, (0.05, 0.0), atol=1e-15)
    assert abs(am.chain_h_bm(CH, q) @ dq) > 1e-3  # no reaction control: that is the point


def test_pinv_is_damped_by_its_own_settings_not_the_2_link_dls():
    """Near a kinematic singularity (|n_J| < pinv_w0) pinv's damping is its own: the
    2-link DLS's settings leave it alone; a larger pinv λ slows it down."""
    q = (1.2, 0.02, 0.0)  # nearly stretched: |n_J| well below 2.6e-3 m²
    k = _kin(q)
    assert k.manip < P.pinv_w0

    def speed(cfg: ControlConfig) -> float:
        ctrl = Controller(cfg, 0.001, analytic_model(load_model(REDUNDANT_MODEL)))
        r = pinv_step(ctrl.params.redundant, k, 0.05, 0.0)
        return float(np.linalg.norm(am.chain_jacobian(CH, q) @ (r.out.dq1, r.out.dq2, r.dq3)))

    base = ControlConfig(links_u=3, **PRESETS_3["redundant-free"])
    dls_changed = base.model_copy(update={"dls": DLSConfig(w0=0.5, lambda_max=0.9)})
    assert speed(dls_changed) == speed(base)
    damped = base.model_copy(update={"redundant": RedundantConfig(pinv_lambda_max=0.2)})
    assert speed(damped) < 0.85 * speed(base)  # 0.037 against 0.047 m/s


def test_the_latch_holds_sigma_through_an_algorithmic_crossing_and_the_tip_reverses():
    """Driven through det J_e = 0 with one command: σ held, the tip turns back (the
    sign mismatch shown), joint speeds finite; without the latch σ flips there."""
    _, alg = _singular_postures()
    q3s = np.linspace(alg[2] - 0.05, alg[2] + 0.05, 41)
    for latch in (True, False):
        st, sigmas, tips, peak = SCState(), [], [], 0.0
        for q3 in q3s:
            q = (alg[0], alg[1], q3)
            k = _kin(q)
            out, st = sc_e_step(P, SZ3, latch, st, k, 0.0, 0.05)
            dq = np.array((out.out.dq1, out.out.dq2, out.dq3))
            peak = max(peak, np.abs(dq).max())
            sigmas.append(out.out.sigma)
            tips.append(np.sign((am.chain_jacobian(CH, q) @ dq)[1]))
        assert peak <= P.dq_cap + 1e-12
        if latch:
            assert len(set(sigmas)) == 1  # held
            assert tips[0] == -tips[-1]  # the tip reverses past the crossing
        else:
            assert sigmas[0] == -sigmas[-1]  # re-evaluated: flips (and would chatter)


def _drive(preset: str, q0, cmd, ticks: int, x_b0: float = 0.0):
    plant = SimPlant(SimConfig(model_path=REDUNDANT_MODEL, q0=q0, x_b0=x_b0))
    plant.configure()
    plant.activate()
    cfg = ControlConfig(links_u=3, **PRESETS_3[preset])
    ctrl = Controller(cfg, plant.control_dt, analytic_model(plant.model))
    rows = np.zeros((ticks, N_COLUMNS))
    for j in range(ticks):
        tick(plant, ctrl, cmd, j * plant.control_dt, False, rows[j])
    return rows


def test_one_arm_drives_its_tip_with_no_reaction_in_the_loop():
    q0 = (math.pi / 2, 0.6, -0.3, math.pi / 2, 0.0)
    push = OperatorCommand((0.05, 0.0), (0.0, 0.0), True, False)
    free = _drive("redundant-free", q0, push, 1500)
    quiet = _drive("redundant-reactionless", q0, push, 1500)
    tip = quiet[:, C["ee_u_x"]]
    assert tip[-1] - tip[0] > 0.03  # the tip went where it was sent
    peak_free = np.abs(free[:, C["x_b"]]).max()
    assert np.abs(quiet[:, C["x_b"]]).max() < 0.1 * peak_free  # and the base stayed quiet
    assert set(REDUNDANT_COLUMNS) <= set(C)
    assert np.any(quiet[:, C["dq_cmd_u3"]] != 0)


def test_the_self_motion_damps_the_base_with_the_tip_held():
    q0 = (1.9, 1.2, -1.6, math.pi / 2, 0.0)
    rest = OperatorCommand((0.0, 0.0), (0.0, 0.0), True, False)
    rows = _drive("redundant-vs", q0, rest, 2000, x_b0=0.002)
    x = np.abs(rows[:, C["x_b"]])
    after = x[1000:].max()
    assert after < 0.05 * 0.002  # free decay would still be at ~64 %
    tip = rows[:, [C["ee_u_x"], C["ee_u_y"]]]
    assert np.abs(tip - tip[0]).max() < 5e-4


def test_the_tracking_cap_of_sc_e_scales_with_the_stick_at_the_stretched_home():
    """SPEC §4.1 on the 3-link arm (tracking is its default): a 2 % push at the stretched
    home gives at most 2 % of dq_cap on any joint (before: 1.23 rad/s)."""
    k = _kin((np.pi / 2, 0.0, 0.0))
    out, _ = sc_e_step(P, SZ3, True, SCState(), k, 0.0, -0.02 * SZ3.nu_max)
    peak = max(abs(out.out.dq1), abs(out.out.dq2), abs(out.dq3))
    assert 0.0 < peak <= 0.02 * P.dq_cap * (1 + 1e-9)


# Start postures (θ_u, x_b0 m) of the tip-hold tests.  HOLD_STARTS: where the self-motion
# damps the base within 0.8 s; WEAK: where it cannot (1.0–1.6 s with or without the hold:
# little coupling there).  The near-algorithmic start (2.0, −0.6, −0.7) from −5 mm, where
# det J_e crosses zero and neither damping nor the hold has authority, is left out
# (closing note of #23).
HOLD_STARTS = [((1.9, 1.2, -1.6), 0.005), ((1.9, 1.2, -1.6), -0.005),
               ((2.4, -1.3, 1.0), 0.005), ((2.4, -1.3, 1.0), -0.005),
               ((1.6, 0.5, -0.4), 0.005), ((1.6, 0.5, -0.4), -0.005),
               ((0.9, 1.6, -0.9), 0.005), ((0.9, 1.6, -0.9), -0.005)]  # fmt: skip
WEAK = [((1.2, 1.0, 0.8), 0.005), ((1.2, 1.0, 0.8), -0.005), ((2.0, -0.6, -0.7), 0.005)]


def _hold_runs(q_u, x_b0) -> dict:
    """(peak, end, settle) of the tip's offset without the hold (0.0) and with (None)."""
    from server.tools.analysis import Log, settle_time
    from server.tools.inputs import track_from_segments
    from server.tools.replay import make_config, run_replay

    track = track_from_segments([(3.0, (0.0, 0.0, 0.0, 0.0), True)])
    start = [f"sim.model_path={REDUNDANT_MODEL}", f"sim.x_b0={x_b0}",
             f"sim.q0=[{q_u[0]}, {q_u[1]}, {q_u[2]}, 1.5707963267948966, 0.0]"]  # fmt: skip
    off = {}
    for gain in (0.0, None):
        extra = [f"redundant.hold_gain={gain}"] if gain is not None else []
        lg = Log(run_replay(track, make_config("redundant-vs", [*start, *extra])), links_u=3)
        tip = np.hypot(lg.ee_u_x - lg.ee_u_x[0], lg.ee_u_y - lg.ee_u_y[0])
        off[gain] = (tip.max(), tip[-500:].max(), settle_time(lg, 0.0, 3.0, lookback=0.0)[1])
    return off


@pytest.mark.parametrize(("q_u", "x_b0"), HOLD_STARTS)
def test_the_tip_is_held_where_it_was_let_go_while_the_arm_damps_the_base(q_u, x_b0):
    """redundant-vs from 5 mm of base deflection, the stick released: the self-motion
    damps the base (≤ 0.8 s to 5 %) and the closed loop on the tip (position and
    measured velocity, the self-motion kept within the joint limits) keeps it within
    0.5 mm of where it was let go and brings it back."""
    off = _hold_runs(q_u, x_b0)
    assert off[0.0][1] > 2e-4  # the drift the loop is for
    peak, end, settle = off[None]
    assert end < 5e-5 and peak < 5e-4 and settle < 0.8, off


@pytest.mark.parametrize(("q_u", "x_b0"), WEAK)
def test_the_tip_is_held_where_the_base_damps_slowly(q_u, x_b0):
    """Where the self-motion has little authority over the base it damps slowly, with
    the hold as without it (so not because of it); the tip is held all the same."""
    off = _hold_runs(q_u, x_b0)
    peak, end, settle = off[None]
    assert end < 5e-5 and peak < 5e-4 and off[0.0][1] > 1e-3, off
    assert 0.8 < off[0.0][2] and settle < 1.1 * off[0.0][2], off
