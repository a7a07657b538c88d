"""Reset to home through the control loop (SPEC §10, control/homing.py): a straight
line in joint space at limited speed, the operator ignored, the e-stop in charge."""

from __future__ import annotations

import math

import numpy as np
import pytest

from server.control.controller import ControlConfig, Controller
from server.control.gamepad import NEUTRAL, OperatorCommand
from server.control.homing import HomingConfig, home_command
from server.control.model import HOME
from server.control.tick import N_COLUMNS, tick
from server.plant.sim import SimConfig, SimPlant
from server.signals import LOG_COLUMNS, ROW_COLUMNS
from tests.conftest import report

C = {n: i for i, n in enumerate(LOG_COLUMNS)}
Q = [C[f"q_{j}"] for j in ("u1", "u2", "l1", "l2")]
DQ_CMD = [C[f"dq_cmd_{j}"] for j in ("u1", "u2", "l1", "l2")]
DQ = [C[f"dq_{j}"] for j in ("u1", "u2", "l1", "l2")]
HOME4 = np.array((*HOME, *HOME))
HOME_SLOTS = np.array((*HOME, 0.0, *HOME))  # the compiled tick's joint slots u1 u2 u3 l1 l2
# the operator pushing hard, deadman held, throughout: homing must ignore it
PUSH = OperatorCommand((0.1, 0.0), (0.0, -0.1), True, False)
AWAY = (2.4, -1.1, 0.9, 0.6)  # every joint off home, by 0.35 to 1.1 rad


def test_the_command_is_one_scale_along_the_straight_line_and_zero_at_home():
    p = HomingConfig().params()
    q = (HOME_SLOTS + np.array([0.8, -0.4, 0.3, 0.2, 0.0])).tolist()
    dq, e = home_command(p, tuple(HOME_SLOTS), tuple(q), (0.0,) * 5)
    assert e == pytest.approx(0.8)
    assert max(abs(v) for v in dq) == pytest.approx(p.speed)  # the speed limit, far away
    ratio = np.array(dq[:4]) / (HOME_SLOTS - np.array(q))[:4]
    assert np.allclose(ratio, ratio[0]) and dq[4] == 0.0  # one factor for all joints
    near = (HOME_SLOTS + 1e-2).tolist()
    dq, _ = home_command(p, tuple(HOME_SLOTS), tuple(near), (0.0,) * 5)
    assert dq[0] == pytest.approx(-p.gain * 1e-2)  # first order near home
    dq, _ = home_command(p, tuple(HOME_SLOTS), tuple((HOME_SLOTS + 5e-4).tolist()), (0.0,) * 5)
    assert dq == (0.0,) * 5


def test_a_joint_not_yet_home_is_given_what_its_drive_needs_to_break_its_friction():
    """The feed-forward (control/homing.py): gain·e plus the drive's frictionloss / kv
    toward home, inside the speed limit; a joint within the tolerance gets gain·e alone;
    the model file's friction and servo gains give it (0 on a frictionless file)."""
    from server.control.modelcheck import analytic_model
    from server.plant.sim import DEFAULT_MODEL, TESTBED_LIKE, load_model

    p = HomingConfig().params()
    brk = (0.01, 0.02, 0.0, 0.03, 0.04)
    off = np.array([3e-3, -3e-3, 0.0, 5e-4, 2e-3])  # l1 within the tolerance
    dq, _ = home_command(p, tuple(HOME_SLOTS), tuple((HOME_SLOTS + off).tolist()), brk)
    assert dq == pytest.approx((-p.gain * 3e-3 - 0.01, p.gain * 3e-3 + 0.02, 0.0,
                                -p.gain * 5e-4, -p.gain * 2e-3 - 0.04))  # fmt: skip
    far = (HOME_SLOTS + np.array([0.8, 0.0, 0.0, 0.0, 0.0])).tolist()
    dq, _ = home_command(p, tuple(HOME_SLOTS), tuple(far), (0.3, 0.0, 0.0, 0.0, 0.0))
    assert dq[0] == -p.speed  # (the speed limit holds)
    tb = load_model(TESTBED_LIKE)
    brk = analytic_model(tb).breakaway
    for slot, joint in ((0, "q_u1"), (1, "q_u2"), (3, "q_l1"), (4, "q_l2")):
        act = next(i for i in range(tb.nu) if tb.actuator_trnid[i, 0] == tb.joint(joint).id)
        f = tb.dof_frictionloss[tb.jnt_dofadr[tb.joint(joint).id]]
        assert brk[slot] == pytest.approx(f / tb.actuator_gainprm[act, 0]) and brk[slot] > 0
    assert analytic_model(load_model(DEFAULT_MODEL)).breakaway == (0.0,) * 5


def test_on_a_robot_with_friction_its_model_takes_the_homing_home_as_fast_as_without():
    """The testbed-like truth (0.03 N m at the shoulders against kv ≈ 3.3): believing a
    frictionless model the last mrad are crawled through (gain·e under f / kv, past 10 s
    from AWAY); believing the truth (a fitted model has its friction.* and servo.kv.*)
    the feed-forward takes it home as a frictionless robot goes, and within tolerance."""
    from server.control.modelcheck import analytic_model
    from server.plant.sim import DEFAULT_MODEL, TESTBED_LIKE, load_model

    def home_s(truth, belief):
        plant = SimPlant(SimConfig(model_path=truth, q0=AWAY))
        plant.activate()
        ctrl = Controller(ControlConfig(), plant.control_dt, analytic_model(load_model(belief)))
        ctrl.request_home()
        rows, _ = _run(plant, ctrl, 30_000, cmd=NEUTRAL)
        return len(rows) * ctrl.dt, np.abs(rows[-1, Q] - HOME4).max(), ctrl.homing

    free, _, _ = home_s(DEFAULT_MODEL, DEFAULT_MODEL)
    crawl, _, _ = home_s(TESTBED_LIKE, DEFAULT_MODEL)
    fed, err, still = home_s(TESTBED_LIKE, TESTBED_LIKE)
    assert not still and err < 2e-3
    assert fed < 1.1 * free and crawl > 1.5 * free, (free, crawl, fed)
    report("homing_friction", {"frictionless_s": free, "friction_nominal_belief_s": crawl,
                               "friction_matched_belief_s": fed})  # fmt: skip


def _run(plant, ctrl, ticks, cmd=PUSH, estop_at=None, halt=True):
    rows = np.zeros((ticks, N_COLUMNS))
    progress = []
    for k in range(ticks):
        if k == estop_at:
            ctrl.request_estop()
        # (halt: the operator's page went away; homing needs none)
        tick(plant, ctrl, cmd, k * ctrl.dt, halt and k > 50, rows[k])
        progress.append(ctrl.home_progress() if ctrl.homing else -1.0)
        if not ctrl.homing and k > 10 and estop_at is None:
            return rows[: k + 1], np.array(progress)
    return rows, np.array(progress)


@pytest.fixture
def away():
    plant = SimPlant(SimConfig(q0=AWAY))
    plant.configure()
    plant.activate()
    ctrl = Controller(ControlConfig(), plant.control_dt)
    ctrl.request_estop()  # a stopped arm, far from home
    ctrl.request_home()  # the operator's reset
    assert not ctrl.estop and ctrl.homing
    return plant, ctrl


def test_a_reset_drives_the_arms_home_at_limited_speed_ignoring_the_stick(away):
    plant, ctrl = away
    rows, progress = _run(plant, ctrl, 20_000)
    home_s = len(rows) * ctrl.dt
    assert not ctrl.homing, "not home within 20 s"
    speed = HomingConfig().speed
    peak_cmd = np.abs(rows[:, DQ_CMD]).max()
    peak_dq = np.abs(rows[:, DQ]).max()
    assert peak_cmd <= speed + 1e-12
    assert peak_dq <= 1.05 * speed  # the servos' lag: no overshoot worth the name
    assert np.abs(rows[-1, Q] - HOME4).max() < 2e-3
    assert np.all(rows[:-1, C["homing"]] == 1) and rows[:, C["estop"]].max() == 0
    assert np.all(rows[:, C["cmd_u_x"]] == 0.0)  # the operator's push never reached an arm
    # a straight line: every joint's remaining fraction is the same along the way
    frac = (rows[:, Q] - HOME4) / (np.array(AWAY) - HOME4)
    assert np.abs(frac - frac[:, :1]).max() < 0.02
    p = progress[progress >= 0]
    assert p[0] < 0.01 and p[-1] > 0.99 and np.all(np.diff(p) > -1e-3)
    # distance 1.1 rad at 0.5 rad/s, then the first-order approach
    assert 2.2 < home_s < 6.0, home_s
    assert ctrl.state == Controller(ControlConfig(), ctrl.dt).state._replace(
        prev=ctrl.state.prev, observer=ctrl.state.observer
    )  # the controllers start afresh (only the observer runs on)
    report("homing", {"home_s": home_s, "peak_cmd_rad_s": float(peak_cmd),
                      "peak_dq_rad_s": float(peak_dq)})  # fmt: skip


def test_an_estop_interrupts_the_travel_home(away):
    plant, ctrl = away
    rows, _ = _run(plant, ctrl, 1500, estop_at=1000)
    assert np.abs(rows[999, DQ_CMD]).max() > 0.1  # on its way
    assert np.all(rows[1000:, DQ_CMD] == 0.0)  # stopped within the tick
    assert ctrl.estop and not ctrl.homing
    assert np.abs(rows[-1, Q] - HOME4).max() > 0.3  # not home: a reset is needed again
    assert math.isclose(rows[-1, C["homing"]], 0.0)


@pytest.mark.parametrize("model", ["trep", "redundant"])
def test_a_homing_leaves_the_base_quiet_from_any_start(model):
    """SPEC §10: the lower arm damps the base all the way home, and the arms are home
    only once it has been quiet: |x_b| ≤ 0.02 mm over the 2 s after (before: 0.065 mm,
    ringing for ~7 s, after an upper-arm drive)."""
    import numpy as np

    from server.control.config import ControlConfig
    from server.control.modelcheck import analytic_model
    from server.control.modes import DEFAULT_PRESET, preset
    from server.control.tick import N_COLUMNS, tick
    from server.plant.sim import SimConfig, SimPlant, resolve_model
    from server.signals import LOG_COLUMNS

    rng = np.random.default_rng(7)
    xb = LOG_COLUMNS.index("x_b")
    for _ in range(3):
        n = 3 if model == "redundant" else 2
        q_u = [rng.uniform(0.3, 2.8), rng.uniform(-1.5, 1.5)] + (
            [rng.uniform(-1.5, 1.5)] if n == 3 else []
        )
        q0 = (*q_u, rng.uniform(0.3, 2.8), rng.uniform(-1.5, 1.5))
        plant = SimPlant(SimConfig(model_path=resolve_model(model), q0=q0))
        plant.configure()
        plant.activate()
        cfg = ControlConfig(links_u=n, **preset(DEFAULT_PRESET[n], n))
        ctrl = Controller(cfg, plant.control_dt, analytic_model(plant.model))
        row = np.zeros(N_COLUMNS)
        ctrl.request_home()
        k = 0
        while ctrl.homing:
            tick(plant, ctrl, NEUTRAL, k * 0.001, False, row)
            k += 1
            assert k < 20_000, "not home within 20 s"
        after = []
        for _ in range(2000):
            tick(plant, ctrl, NEUTRAL, k * 0.001, False, row)
            k += 1
            after.append(abs(row[xb]))
        assert max(after) <= 2e-5, (q0, max(after))
        home = (*HOME, *(0.0,) * (n - 2), *HOME)
        np.testing.assert_allclose(plant.data.qpos[1:], home, atol=2e-3)


@pytest.mark.parametrize("model", ["trep", "redundant"])
def test_a_reset_to_ready_bends_both_elbows_away_from_every_singularity(model):
    """#35 item 6: home is exactly singular (det J = 0: a first sideways push stalls);
    a reset to "ready" travels from home the same guarded way (speed limit, the base
    damped and quiet at the end) to the bent posture, and a drive from there follows
    the stick at once.  The posture is a physical one: J well away from rank loss, and
    on the 3-link arm det J_e too (its algorithmic singularity)."""
    from server.control.config import READY_SLOTS, ControlConfig
    from server.control.model import chain_jacobian, det_e_max, extended_jacobian
    from server.control.modelcheck import analytic_model
    from server.control.modes import DEFAULT_PRESET, preset
    from server.plant.sim import SimConfig, SimPlant, resolve_model

    n = 3 if model == "redundant" else 2
    plant = SimPlant(SimConfig(model_path=resolve_model(model)))
    plant.configure()
    plant.activate()
    model_ = analytic_model(plant.model)
    cfg = ControlConfig(links_u=n, **preset(DEFAULT_PRESET[n], n))
    ctrl = Controller(cfg, plant.control_dt, model_)
    ready = np.array(READY_SLOTS[n])
    slots = [0, 1, 2, 3, 4] if n == 3 else [0, 1, 3, 4]
    R = {c: i for i, c in enumerate(ROW_COLUMNS)}
    row, xb, k = np.zeros(N_COLUMNS), R["x_b"], 0
    ctrl.request_home(ready=True)
    assert ctrl.homing and ctrl.state.home_ready
    peak, peak_l = 0.0, 0.0
    while ctrl.homing:
        tick(plant, ctrl, PUSH, k * 0.001, False, row)  # the stick pushed: ignored
        peak = max(peak, np.abs(row[[R[f"dq_cmd_{j}"] for j in _joints(n)[:n]]]).max())
        peak_l = max(peak_l, np.abs(row[[R["dq_cmd_l1"], R["dq_cmd_l2"]]]).max())
        k += 1
        assert k < 20_000, "not at ready within 20 s"
    assert not ctrl.state.home_ready  # (a later reset goes home unless asked again)
    assert peak <= HomingConfig().speed + 1e-12
    assert peak_l <= 1.01 * HomingConfig().speed  # (the lower arm damps the base on its way)
    q = plant.data.qpos[1:]
    np.testing.assert_allclose(q, ready[slots], atol=2e-3)
    assert abs(row[xb]) <= HomingConfig().quiet
    ch = model_.upper
    q_u = q[:n]
    J = chain_jacobian(ch, q_u)
    if n == 2:  # |det J| against its largest (l1 l2): the 2-link arm's singularity measure
        assert abs(np.linalg.det(J)) > 0.5 * ch.lengths[0] * ch.lengths[1]
    else:  # far from rank loss (J), and from the algorithmic singularity (det J_e)
        sv = np.linalg.svd(J)[1]
        assert sv[1] / sv[0] > 0.3, sv
        assert abs(np.linalg.det(extended_jacobian(ch, q_u))) > 0.3 * det_e_max(ch)
    # a sideways push from ready moves the tip sideways at once (at home it stalls)
    ctrl.request_estop()
    ctrl.reset()
    x0 = row[R["ee_u_x"]]
    side = OperatorCommand((0.05, 0.0), (0.0, 0.0), True, False)
    for _ in range(400):
        tick(plant, ctrl, side, k * 0.001, False, row)
        k += 1
    assert row[R["ee_u_x"]] - x0 > 5e-3, (x0, row[R["ee_u_x"]])
    assert row[R["stall_u"]] == 0


def _joints(n: int) -> list[str]:
    return ["u1", "u2", "u3", "l1", "l2"] if n == 3 else ["u1", "u2", "l1", "l2"]
