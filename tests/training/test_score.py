"""The training score (SPEC §13) against a hand computation on small recordings built
row by row, and the same result however the rows arrive (the console feeds them as
recorded, `trep score` in the file's pieces)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from server.control.exchange import EV_DISTURB, RING_FIELDS
from server.control.limits import LIMIT_ACCEL, LIMIT_POSITION
from server.recording.store import I_EVENTS
from server.signals import ROW_COLUMNS
from server.training.score import Scorer, score_rows
from server.training.tasks import Task

C = {c: i for i, c in enumerate(ROW_COLUMNS)}
DT = 0.001


def rows(n: int) -> np.ndarray:
    """n stored rows at rest: both tips at home (0, 0.2)."""
    r = np.zeros((n, len(ROW_COLUMNS) + len(RING_FIELDS)))
    r[:, C["ee_u_y"]] = r[:, C["ee_l_y"]] = 0.2
    r[:, C["det_j_u"]] = 1e-3
    return r


def task(**kw) -> Task:
    base = {"name": "t", "kind": "reach", "description": "d", "preset": "sc",
            "time_limit_s": 10.0, "par_time_s": 1.0, "dwell_s": 0.1, "base_ref_m": 1e-3,
            "jerk_ref": 5.0, "targets": [{"x": 0.0, "y": 0.15, "r": 0.01}]}  # fmt: skip
    return Task.model_validate({**base, **kw})


def test_a_reach_scores_as_computed_by_hand_and_ignores_what_follows_its_end():
    r = rows(2000)
    r[500:, C["ee_u_y"]] = 0.15  # one jump onto the target's centre at row 500
    k = np.arange(2000)
    a = 0.5e-3
    r[:, C["x_b"]] = a * np.sin(2 * np.pi * k / 100)  # 10 Hz, 6 whole periods by row 600
    r[100:110, C["limit_flags"]] = LIMIT_POSITION  # two range-limit episodes...
    r[200:205, C["limit_flags"]] = LIMIT_POSITION
    r[300, C["limit_flags"]] = LIMIT_ACCEL  # ...and the acceleration shaper: not a hit
    r[50:60, C["stall_u"]] = 1
    r[400, C["mismatch_l"]] = 1
    r[450:461, C["estop"]] = 1
    r[:, C["cmd_u_y"]] = 0.5 * (k * DT) ** 2  # a command of constant jerk 2·0.5 = 1 m/s³
    # after the end (held 100 rows from row 500: done at row 600) nothing counts
    r[600:, C["x_b"]] = 5e-3
    r[700:710, C["limit_flags"]] = LIMIT_POSITION
    r[800:, C["cmd_u_y"]] = 0.0
    res = score_rows(task(), DT, [r])

    assert res["completed"] and res["state"] == "done" and res["reason"] is None
    assert res["time_s"] == pytest.approx(0.6)
    assert res["targets_reached"] == 1 and res["progress"] == 1.0
    # the tips travelled 0.05 m; the straight way to the disc's edge is 0.04 m
    assert res["path_m"] == pytest.approx(0.05) and res["straight_m"] == pytest.approx(0.04)
    assert res["path_efficiency"] == pytest.approx(0.8)
    assert res["base_peak_m"] == pytest.approx(a, rel=1e-12)
    rms = math.sqrt(np.mean(r[:600, C["x_b"]] ** 2))
    assert res["base_rms_m"] == pytest.approx(rms, rel=1e-12)
    assert rms == pytest.approx(a / math.sqrt(2), rel=1e-9)
    assert (res["limit_hits"], res["stalls"], res["sign_mismatches"], res["estops"]) == (2, 1, 1, 1)
    assert res["jerk_rms"] == pytest.approx(1.0, abs=1e-4)
    b = 0.5 * math.exp(-a / 1e-3) + 0.5 * math.exp(-3 * rms / 1e-3)
    quality = 0.25 * 1.0 + 0.15 * 0.8 + 0.35 * b + 0.25 * math.exp(-1.0 / 5.0)
    assert res["total"] == round(100 * quality - 5 * (2 + 1 + 1) - 20 * 1, 1)
    assert res["components"]["base"] == pytest.approx(b, abs=1e-4)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_result_is_the_same_whatever_pieces_the_rows_come_in(seed):
    rng = np.random.default_rng(seed)
    r = rows(13_000)
    r[:, C["x_b"]] = rng.normal(0, 1e-4, 13_000)
    r[:, C["cmd_u_x"]] = rng.normal(0, 0.01, 13_000)
    r[:, C["ee_u_x"]] = np.cumsum(rng.normal(0, 1e-5, 13_000))
    t = task(time_limit_s=11.5)
    whole = score_rows(t, DT, [r])
    cuts = np.sort(rng.choice(np.arange(1, 13_000), size=40, replace=False))
    assert score_rows(t, DT, np.split(r, cuts)) == whole
    assert not whole["completed"] and "time limit" in whole["reason"]
    assert whole["time_s"] == pytest.approx(11.5) and whole["total"] == 0.0


def test_live_score_runs_ahead_of_the_blocks_and_the_state_follows_the_rows():
    s = Scorer(task(), DT)
    r = rows(300)
    r[:, C["x_b"]] = 2e-4
    s.add(r)
    live = s.live()
    assert live["state"] == "running" and live["base_peak_m"] == pytest.approx(2e-4)
    assert s.state == "running" and s.step == 0


def test_quiet_transport_fails_when_the_base_goes_over_its_bound():
    r = rows(2000)
    r[300, C["x_b"]] = -3e-4
    res = score_rows(task(kind="quiet-transport", base_bound_m=2e-4), DT, [r])
    assert not res["completed"] and "0.2 mm" in res["reason"]
    assert res["time_s"] == pytest.approx(0.301)


def test_a_singularity_pass_counts_only_after_the_first_target_and_a_held_mismatch_fails():
    two = [{"x": 0.0, "y": 0.15, "r": 0.01}, {"x": 0.0, "y": 0.15, "r": 0.01}]
    t = task(kind="singularity", targets=two, passes=1, grace_s=0.05)
    r = rows(1000)
    r[:, C["ee_u_y"]] = 0.15  # at the target throughout: T1 at row 100
    r[:50, C["det_j_u"]] = -1e-3  # a sign change before T1: not a pass
    r[300:, C["det_j_u"]] = -1e-3  # the pass, at row 300
    res = score_rows(t, DT, [r])
    assert res["completed"] and res["passes"] == 1
    assert res["time_s"] == pytest.approx(0.4)  # the last target held 100 rows after it
    r[500:, C["mismatch_u"]] = 1  # (after the end: nothing)
    assert score_rows(t, DT, [r]) == res
    r[150:300, C["mismatch_u"]] = 1  # held 150 rows > 50 of grace, before the pass
    bad = score_rows(t, DT, [r])
    assert not bad["completed"] and "sign mismatch" in bad["reason"]
    assert bad["time_s"] == pytest.approx(0.201)


def test_damp_is_timed_from_the_kick_until_the_base_is_quiet_for_the_dwell():
    t = task(kind="damp", targets=[], disturbance_m=3e-3, base_bound_m=3e-4, dwell_s=0.2)
    r = rows(3000)
    r[10, I_EVENTS] = EV_DISTURB
    k = np.arange(3000)
    r[10:, C["x_b"]] = 3e-3 * np.exp(-(k[10:] - 10) / 400.0)  # below 0.3 mm from row 932
    quiet = 10 + math.ceil(400 * math.log(10))  # the first row at or under 0.3 mm
    res = score_rows(t, DT, [r])
    assert res["completed"] and res["path_efficiency"] is None
    assert res["time_s"] == pytest.approx((quiet + 200 - 10) * DT, abs=2e-3)
    assert res["components"]["efficiency"] is None


def test_dual_needs_both_arms_on_their_targets_together():
    tg = [{"x": 0.0, "y": 0.15, "r": 0.01, "arm": "u", "step": 0},
          {"x": 0.0, "y": 0.15, "r": 0.01, "arm": "l", "step": 0}]  # fmt: skip
    t = task(kind="dual", targets=tg, set=["lower.role=teleop"])
    r = rows(1000)
    r[0:300, C["ee_u_y"]] = 0.15
    r[250:600, C["ee_l_y"]] = 0.15  # together for 50 rows only: short of the dwell
    res = score_rows(t, DT, [r])
    assert not res["completed"] and res["targets_reached"] == 0
    r[0:600, C["ee_u_y"]] = 0.15  # together from row 250 for 100 rows
    res = score_rows(t, DT, [r])
    assert res["completed"] and res["time_s"] == pytest.approx(0.35)
