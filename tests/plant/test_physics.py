"""Physics tested against physics (SPEC §2.2, §2.3)."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from server.control import model as am
from server.plant.sim import SimConfig, SimPlant, load_model
from server.tools.inputs import SINGULARITY
from tests.conftest import replay, report
from tests.plant.physics_util import energy, free_decay_fit, integrate_base, total_x_momentum

P = am.PlantParams()
ARM = am.ArmParams()


def _coupling(log) -> np.ndarray:
    return am.coupling_momentum(ARM, np.c_[log.q_u1, log.q_u2], np.c_[log.dq_u1, log.dq_u2]) + (
        am.coupling_momentum(ARM, np.c_[log.q_l1, log.q_l2], np.c_[log.dq_l1, log.dq_l2])
    )


@pytest.mark.parametrize(
    ("integrator", "tol"),
    # RK4 is not exact here: the servos' torque saturation is a discontinuity.
    [(mujoco.mjtIntegrator.mjINT_IMPLICITFAST, 5e-3), (mujoco.mjtIntegrator.mjINT_RK4, 1e-6)],
    ids=["implicitfast", "rk4"],
)
def test_x_momentum_conserved_without_spring_and_damper(integrator, tol):
    m = load_model()
    m.jnt_stiffness[0] = 0.0
    m.dof_damping[0] = 0.0
    m.opt.integrator = integrator
    plant = SimPlant(SimConfig(sensor_noise=False), model=m)
    plant.configure()
    plant.activate()
    rng = np.random.default_rng(0)
    total, base_share, analytic = [], [], []
    for k in range(3000):
        if k % 200 == 0:  # the arms are driven hard, by internal forces only
            cmd = tuple(rng.uniform(-2.0, 2.0, 4))
        plant.write(cmd)
        mujoco.mj_forward(plant.model, plant.data)  # M at the new posture
        r = plant.read()
        total.append(total_x_momentum(plant.model, plant.data))
        base_share.append(P.H_b * r.truth.dx_b)
        tq, tdq = np.array(r.truth.q), np.array(r.truth.dq)
        analytic.append(
            P.H_b * r.truth.dx_b
            + am.coupling_momentum(ARM, tq[:2], tdq[:2])
            + am.coupling_momentum(ARM, tq[2:], tdq[2:])
        )
    scale = np.max(np.abs(base_share))
    assert scale > 0.05  # the base really was pushed around
    assert np.max(np.abs(total)) < tol * scale
    # Our analytic H_b ẋ_b + Σ H_bm θ̇ is the same quantity as MuJoCo's M[0] q̇.
    np.testing.assert_allclose(analytic, total, atol=1e-9)


@pytest.mark.parametrize(
    ("integrator", "tol"),
    [(mujoco.mjtIntegrator.mjINT_IMPLICITFAST, 5e-3), (mujoco.mjtIntegrator.mjINT_RK4, 1e-8)],
    ids=["implicitfast", "rk4"],
)
def test_energy_conserved_without_damping_or_actuation(integrator, tol):
    m = load_model()
    m.dof_damping[0] = 0.0
    m.actuator_gainprm[:, 0] = 0.0
    m.actuator_biasprm[:, :] = 0.0
    # Free-spinning arms would hit the mechanical stops, whose soft constraints
    # dissipate energy: this test is about the equations of motion.
    m.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_LIMIT
    m.opt.integrator = integrator
    d = mujoco.MjData(m)
    d.qpos[:] = [0.005, 1.0, 0.5, 2.0, -0.7]
    d.qvel[:] = [0.0, 1.0, -2.0, 0.5, 1.5]
    mujoco.mj_forward(m, d)
    e0 = energy(m, d, P.K_b)
    es = []
    for _ in range(10_000):  # 10 s
        mujoco.mj_step(m, d)
        es.append(energy(m, d, P.K_b))
    drift = np.max(np.abs(np.array(es) - e0)) / e0
    assert drift < tol


def test_logged_base_motion_satisfies_exact_base_equation():
    log = replay(SINGULARITY)
    assert np.max(np.abs(log.x_b)) > 5e-4  # the manoeuvre does shake the base
    x_int = integrate_base(log.t, _coupling(log), P, log.x_b[0], log.dx_b[0])
    rel_rms = np.sqrt(np.mean((x_int - log.x_b) ** 2)) / np.sqrt(np.mean(log.x_b**2))
    report("base-equation", {"relative_rms_error": rel_rms})
    assert rel_rms <= 0.02


def test_free_decay_with_arms_locked_matches_omega_n_and_zeta():
    m = load_model(lock_arms=True)
    assert m.nv == 1
    d = mujoco.MjData(m)
    d.qpos[0] = 0.005
    t, x = [], []
    for _ in range(10_000):
        t.append(d.time)
        x.append(d.qpos[0])
        mujoco.mj_step(m, d)
    omega_n, zeta = free_decay_fit(np.array(t), np.array(x))
    report("free-decay-locked", {"omega_n": omega_n, "zeta": zeta})
    assert omega_n == pytest.approx(11.12, rel=0.01)
    assert zeta == pytest.approx(0.040, rel=0.01)


def test_free_decay_with_arms_held_by_servos_adds_a_little_damping():
    plant = SimPlant(SimConfig(x_b0=0.005, sensor_noise=False))
    plant.configure()
    plant.activate()
    t, x = [], []
    for _ in range(10_000):
        r = plant.read()
        t.append(r.t)
        x.append(r.truth.x_b)
        plant.write((0.0, 0.0, 0.0, 0.0))
    omega_n, zeta = free_decay_fit(np.array(t), np.array(x))
    report("free-decay-servo-held", {"omega_n": omega_n, "zeta": zeta, "zeta_locked": P.zeta})
    # SPEC §2.2: ζ ≈ 0.046 with 25 Hz servos; compliance adds damping, never removes it.
    assert P.zeta * 1.05 < zeta < 0.055
    assert omega_n == pytest.approx(11.12, rel=0.02)
