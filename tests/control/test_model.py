"""The controllers' analytic model against MuJoCo's model of the same plant."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from server.control import model as am
from server.control.modelcheck import plant_params_from_model
from server.plant.sim import load_model

P = am.ArmParams()
RNG = np.random.default_rng(42)
POSTURES = RNG.uniform(-np.pi, np.pi, size=(25, 5))
POSTURES[:, 0] = RNG.uniform(-0.01, 0.01, size=25)  # base deflection


@pytest.fixture(scope="module")
def mj():
    m = load_model()
    return m, mujoco.MjData(m)


def _at(m, d, qpos):
    d.qpos[:] = qpos
    mujoco.mj_forward(m, d)
    full = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, full)
    return full


@pytest.mark.parametrize("qpos", POSTURES, ids=[f"posture{i}" for i in range(len(POSTURES))])
def test_h_bm_and_h_b_match_mujoco_mass_matrix(mj, qpos):
    m, d = mj
    M = _at(m, d, qpos)
    np.testing.assert_allclose(M[0, 0], am.PlantParams().H_b, rtol=1e-6)
    np.testing.assert_allclose(M[0, 1:3], am.h_bm(P, qpos[1:3]), atol=1e-7)
    np.testing.assert_allclose(M[0, 3:5], am.h_bm(P, qpos[3:5]), atol=1e-7)
    # The arms are coupled only through the base: no direct arm-arm inertia.
    np.testing.assert_allclose(M[1:3, 3:5], 0.0, atol=1e-12)


@pytest.mark.parametrize("qpos", POSTURES[:10], ids=[f"posture{i}" for i in range(10)])
def test_fk_and_jacobian_match_mujoco_sites(mj, qpos):
    m, d = mj
    _at(m, d, qpos)
    base = d.xpos[m.body("base").id]
    for arm, sl in (("u", slice(1, 3)), ("l", slice(3, 5))):
        sid = m.site(f"{arm}_tip").id
        np.testing.assert_allclose(d.site_xpos[sid][:2] - base[:2], am.fk(P, qpos[sl]), atol=1e-12)
        jacp = np.zeros((3, m.nv))
        mujoco.mj_jacSite(m, d, jacp, None, sid)
        np.testing.assert_allclose(jacp[:2, sl], am.jacobian(P, qpos[sl]), atol=1e-12)
        np.testing.assert_allclose(jacp[:2, 0], [1.0, 0.0], atol=1e-12)  # the base column


def test_model_file_parameters_match_the_analytic_plant():
    pp = plant_params_from_model(load_model())
    ref = am.PlantParams()
    assert pp.H_b == pytest.approx(ref.H_b, rel=1e-9)
    assert pp.K_b == ref.K_b and pp.D_b == ref.D_b
    assert ref.omega_n == pytest.approx(11.12, abs=0.005)
    assert ref.zeta == pytest.approx(0.040, abs=0.0005)


def test_adjugate_identity_and_det():
    q = RNG.uniform(-np.pi, np.pi, size=(100, 2))
    J = am.jacobian(P, q)
    JA = J @ am.adjugate(J)
    det = am.det_j(P, q)
    np.testing.assert_allclose(JA, det[:, None, None] * np.eye(2), atol=1e-15)
    np.testing.assert_allclose(det, np.linalg.det(J), atol=1e-15)


def test_scalar_twin_equals_vectorised_model():
    for q1, q2 in RNG.uniform(-np.pi, np.pi, size=(50, 2)):
        k = am.arm_kin(P.geometry, q1, q2)
        np.testing.assert_allclose((k.x, k.y), am.fk(P, (q1, q2)), atol=1e-15)
        np.testing.assert_allclose(
            ((k.j11, k.j12), (k.j21, k.j22)), am.jacobian(P, (q1, q2)), atol=1e-15
        )
        assert k.det == pytest.approx(am.det_j(P, (q1, q2)), abs=1e-16)
        np.testing.assert_allclose((k.hbm1, k.hbm2), am.h_bm(P, (q1, q2)), atol=1e-15)
        u = RNG.normal(size=2)
        np.testing.assert_allclose(
            am.adj_mul(k, *u), am.adjugate(am.jacobian(P, (q1, q2))) @ u, atol=1e-15
        )


def test_h_bm_is_derivative_of_mass_moment():
    # H_bm = d(Σ m_i x_i)/dq, checked by central differences.
    q = RNG.uniform(-np.pi, np.pi, size=2)
    h = 1e-6
    num = [
        (am.mass_moment_x(P, q + h * e) - am.mass_moment_x(P, q - h * e)) / (2 * h)
        for e in np.eye(2)
    ]
    np.testing.assert_allclose(num, am.h_bm(P, q), atol=1e-9)
