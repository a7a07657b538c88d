"""The event log's reading of the loop's state (console/notices.py): each edge told
once, with a sentence; limits name the joint; a held arm's noisy σ is no news."""

from __future__ import annotations

import math

from server.console.notices import Notices, StateWatch, limit_text
from server.control.limits import LIMIT_POSITION, LIMIT_SPEED, LimitConfig
from server.signals import LOG_COLUMNS

QUIET = {c: 0.0 for c in LOG_COLUMNS} | {"sigma_u": 1.0, "sigma_l": 1.0, "q_u1": math.pi / 2}


def _watch():
    got = []
    w = StateWatch(lambda kind, text, level, **data: got.append((kind, text, level)))
    return w, got


def test_each_edge_is_told_once_with_its_sentence():
    w, got = _watch()
    lim = LimitConfig()
    w.see(QUIET, {"stale": 0}, True, lim)
    driving = QUIET | {"cmd_u_y": -0.05, "deadman": 1.0}
    w.see(driving | {"sigma_u": -1.0}, {"stale": 0}, True, lim)  # a re-take while driven
    w.see(driving | {"sigma_u": -1.0, "stall_u": 1.0}, {"stale": 0}, True, lim)
    w.see(driving | {"sigma_u": -1.0, "stall_u": 1.0}, {"stale": 0}, True, lim)  # held: once
    w.see(QUIET | {"sigma_u": -1.0}, {"stale": 1}, True, lim)
    kinds = [k for k, _, _ in got]
    assert kinds == ["retake", "stall", "input_stall"]
    assert "σ = -1" in got[0][1] and got[1][2] == "warn"


def test_a_held_arm_flipping_sign_at_its_singularity_is_no_news():
    w, got = _watch()
    for k in range(10):  # the lower arm held outstretched: σ follows the noise of det J
        w.see(QUIET | {"sigma_l": 1.0 if k % 2 else -1.0}, {"stale": 0}, False, LimitConfig())
    assert got == []


def test_a_limit_names_the_joint_and_the_scale():
    s = QUIET | {"q_u1": math.radians(-19.9), "limit_scale": 0.25, "dq_cmd_u2": 2.9}
    text = limit_text(LIMIT_POSITION | LIMIT_SPEED, s, LimitConfig())
    assert "joint u1 at its lower position limit (-19.9°)" in text
    assert "speed limit 3 rad/s (fastest joint u2)" in text and "×0.25" in text


def test_the_log_keeps_order_and_gives_what_is_new():
    n = Notices()
    for i in range(5):
        n.add("estop", f"stop {i}", "bad")
    assert [x.text for x in n.after(3)] == ["stop 3", "stop 4"] and n.last == 5
