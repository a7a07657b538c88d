"""SC through the stretched singularity vs the baselines, on replays (SPEC §4.1).

Every figure here is measured from the logs; the assertions compare methods.
"""

from __future__ import annotations

import numpy as np
import pytest

from server.control import model as am
from server.tools import inputs
from server.tools.analysis import Log, direction_error_deg
from tests.conftest import replay, report

P = am.ArmParams()
Z = (0.0, 0.0, 0.0, 0.0)
# From the singular home: pull back, pause (deadman held), push out through θ2 = 0,
# release, push out again, let go.
THROUGH = [
    (0.3, Z, False),
    (1.2, (0.0, 0.8, 0.0, 0.0), True),
    (0.4, Z, True),
    (2.0, (0.0, -0.8, 0.0, 0.0), True),
    (0.5, Z, True),
    (1.0, (0.0, -0.8, 0.0, 0.0), True),
    (0.5, Z, False),
]
EXTEND = (1.9, 3.9)  # the push that crosses θ2 = 0
# Approaching the singularity from a bent posture, diagonal command.
APPROACH = inputs.APPROACH
START = inputs.APPROACH_START


def _tip_cmd(log: Log) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    q = np.c_[log.q_u1, log.q_u2]
    tip = np.einsum("nij,nj->ni", am.jacobian(P, q), np.c_[log.dq_cmd_u1, log.dq_cmd_u2])
    cmd = np.c_[log.cmd_u_x, log.cmd_u_y]
    moving = (np.linalg.norm(cmd, axis=1) > 0) & (np.linalg.norm(tip, axis=1) > 1e-12)
    return tip, cmd, moving


def _direction_error(log: Log, expect_sc_sign: bool) -> np.ndarray:
    return direction_error_deg(log, sc_sign=expect_sc_sign)


@pytest.fixture(scope="module")
def sc_log() -> Log:
    return replay(THROUGH, "sc")


@pytest.fixture(scope="module")
def nolatch_log() -> Log:
    return replay(THROUGH, "sc-nolatch")


def test_sc_tip_velocity_is_parallel_to_the_command(sc_log):
    err = _direction_error(sc_log, expect_sc_sign=True)
    assert len(err) > 3000
    assert np.percentile(err, 99) <= 1.0


def test_sc_joint_speeds_and_accelerations_stay_within_limits(sc_log):
    dq_cmd = np.c_[sc_log.dq_cmd_u1, sc_log.dq_cmd_u2, sc_log.dq_cmd_l1, sc_log.dq_cmd_l2]
    assert np.max(np.abs(dq_cmd)) <= 3.0 + 1e-9
    assert np.max(np.abs(np.diff(dq_cmd, axis=0))) / 1e-3 <= 30.0 + 1e-6
    dq = np.c_[sc_log.dq_u1, sc_log.dq_u2]
    assert np.max(np.abs(dq)) <= 3.05  # the servos' actual speed follows


def test_sc_leaves_home_and_crosses_theta2_zero_on_a_held_sign(sc_log):
    log = sc_log
    assert log.q_u2[0] == 0.0 and log.det_j_u[0] == 0.0
    commanded = np.hypot(log.cmd_u_x, log.cmd_u_y) > 0
    crossing = np.where((np.sign(log.q_u2[1:]) * np.sign(log.q_u2[:-1]) < 0) & commanded[1:])[0]
    assert len(crossing) >= 1
    seg = (log.t >= EXTEND[0]) & (log.t < EXTEND[1]) & commanded
    assert np.all(log.latch_u[seg] == 1)
    assert len(np.unique(log.sigma_u[seg])) == 1  # held all through the push
    assert np.degrees(log.q_u2[seg][-1]) < -20.0  # really went through, not stuck at 0
    # after the release the sign is re-taken and the tip follows the command again
    # (until it reaches θ2 = 0 once more: the first 0.3 s of the next push)
    again = (log.t >= 4.4) & (log.t < 4.7) & commanded
    assert again.sum() > 200
    assert np.all(log.mismatch_u[again] == 0)
    assert np.all(log.sigma_u[again] == -1)


def test_mismatch_flag_is_set_exactly_while_sigma_differs_from_sgn_det(sc_log):
    log = sc_log
    s_det = np.sign(log.det_j_u)
    expected = (s_det != 0) & (log.sigma_u != s_det)
    assert np.array_equal(log.mismatch_u == 1, expected)
    assert np.sum(expected) > 100  # it did happen
    assert np.all(log.latch_u[expected] == 1)  # only a held sign can disagree


def test_without_latch_the_arm_chatters_at_the_singularity(sc_log, nolatch_log):
    seg = (nolatch_log.t >= EXTEND[0]) & (nolatch_log.t < EXTEND[1])
    flips_nolatch = int(np.sum(np.diff(nolatch_log.sigma_u[seg]) != 0))
    flips_latch = int(np.sum(np.diff(sc_log.sigma_u[seg]) != 0))
    dq2_reversals = int(np.sum(np.diff(np.sign(nolatch_log.dq_cmd_u2[seg])) != 0))
    stuck_deg = float(np.max(np.abs(np.degrees(nolatch_log.q_u2[seg][-500:]))))
    report(
        "sc-latch",
        {
            "sigma_flips_latch": flips_latch,
            "sigma_flips_nolatch": flips_nolatch,
            "dq2_reversals_nolatch": dq2_reversals,
            "nolatch_q2_last_0.5s_max_abs_deg": stuck_deg,
        },
    )
    assert flips_latch == 0
    assert flips_nolatch >= 5 and dq2_reversals >= 5
    assert stuck_deg < 5.0  # trapped at θ2 ≈ 0 instead of passing through


@pytest.fixture(scope="module")
def approach_logs() -> dict[str, Log]:
    return {p: replay(APPROACH, p, [START]) for p in ("sc", "dls", "jinv")}


def test_sc_vs_dls_vs_jinv_near_the_singularity(approach_logs):
    figures = {}
    for name, log in approach_logs.items():
        err = _direction_error(log, expect_sc_sign=name == "sc")
        tip, cmd, moving = _tip_cmd(log)
        speed = np.linalg.norm(tip[moving], axis=1) / np.linalg.norm(cmd[moving], axis=1)
        figures[name] = {
            "direction_error_p99_deg": float(np.percentile(err, 99)),
            "direction_error_median_deg": float(np.median(err)),
            "peak_joint_speed": float(np.max(np.abs(np.c_[log.dq_cmd_u1, log.dq_cmd_u2]))),
            "tip_speed_ratio_median": float(np.median(speed)),
            "peak_base_deflection_mm": float(1e3 * np.max(np.abs(log.x_b))),
        }
    report("sc-vs-baselines", figures)
    sc, dls, jinv = figures["sc"], figures["dls"], figures["jinv"]
    assert sc["direction_error_p99_deg"] <= 1.0
    assert sc["peak_joint_speed"] < 3.0
    # inverse Jacobian: saturates at the clamp and loses the direction
    assert jinv["peak_joint_speed"] == pytest.approx(3.0)
    assert jinv["direction_error_p99_deg"] > 20.0
    # DLS: slows down and deviates from the commanded direction
    assert dls["tip_speed_ratio_median"] < 0.8
    assert dls["direction_error_median_deg"] > 10.0
    assert sc["peak_base_deflection_mm"] < jinv["peak_base_deflection_mm"]


def test_tracking_mode_keeps_command_speed_away_from_singularity():
    log = replay(APPROACH, "sc", [START, 'sc.b_mode="tracking"'])
    tip, cmd, moving = _tip_cmd(log)
    far = moving & (np.abs(log.det_j_u) > 0.005) & (log.limit_flags == 0)
    ratio = np.linalg.norm(tip[far], axis=1) / np.linalg.norm(cmd[far], axis=1)
    assert far.sum() > 200
    assert np.median(ratio) == pytest.approx(1.0, abs=0.01)
    assert np.percentile(_direction_error(log, True), 99) <= 1.0
    assert np.max(np.abs(np.c_[log.dq_cmd_u1, log.dq_cmd_u2])) <= 3.0 + 1e-9
