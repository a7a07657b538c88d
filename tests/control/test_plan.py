"""A committed plan, onboard (SPEC §12): its frames drive from where it lands, the
tip is held against its path, and it aborts itself when the tip leaves the path by
more than the tolerance, or a limit acts that it did not meet."""

from __future__ import annotations

import numpy as np
import pytest

from server.control.plan import (
    ABORTED,
    DONE,
    FRAME_W,
    MAX_FRAMES,
    PLAN_SIZE,
    RUNNING,
    WHY_CANCEL,
    WHY_ESTOP,
    WHY_LIMIT,
    WHY_PATH,
    OnboardPlan,
    pack,
)
from server.signals import N_AXES, ROW_COLUMNS

C = {n: i for i, n in enumerate(ROW_COLUMNS)}


def _plan(tol_m: float = 0.005, flags_at: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    frames = np.zeros((3, FRAME_W))
    frames[:, 0] = (0.0, 0.5, 1.0)
    frames[0, 1], frames[1, 1] = 0.4, -0.4  # the stick; the last frame lets go
    frames[:2, 1 + N_AXES + 4] = 1.0  # the deadman held
    t = np.arange(0.0, 2.0 + 1e-9, 0.01)
    path = np.zeros((len(t), 6))
    path[:, 0], path[:, 1], path[:, 2] = t, 0.1 * t, 0.2  # the tip along x
    if flags_at is not None:
        path[np.abs(t - flags_at) < 0.015, 5] = 2.0
    return frames, path


def _row(t: float, x: float, y: float = 0.2, flags: float = 0.0) -> np.ndarray:
    row = np.zeros(len(ROW_COLUMNS))
    row[C["t"]], row[C["ee_u_x"]], row[C["ee_u_y"]], row[C["ee_l_y"]] = t, x, y, 0.0
    row[C["limit_flags"]] = flags
    return row


def _loaded(**kw) -> OnboardPlan:
    frames, path = _plan(**kw)
    p = OnboardPlan()
    p.load(pack(frames, path, kw.get("tol_m", 0.005), 7), 10.0)  # lands at t = 10 s
    return p


def test_the_plan_drives_from_where_it_lands_then_lets_go_and_is_done():
    p = _loaded()
    assert p.state == RUNNING and p.version == 7
    axes, buttons = p.frame(10.2)
    assert axes[0] == 0.4 and buttons[4] == 1.0
    assert p.frame(10.7)[0][0] == -0.4
    axes, buttons = p.frame(11.5)  # after the last frame: let go (its planned stop)
    assert not any(axes) and not any(buttons)
    for t in np.arange(10.0, 12.0, 0.01):  # on its path all the way
        p.check(_row(t, 0.1 * (t - 10.0)))
    assert p.state == RUNNING and p.dev_max_mm < 1e-6
    assert p.frame(12.05) is None and p.state == DONE  # its path is over


def test_the_tip_off_its_path_by_more_than_the_tolerance_aborts_the_plan():
    p = _loaded(tol_m=0.002)
    p.check(_row(10.5, 0.05 + 0.0015))  # 1.5 mm off: within 2 mm
    assert p.state == RUNNING and p.dev_mm == pytest.approx(1.5)
    p.check(_row(10.6, 0.06 + 0.0025))
    assert p.state == ABORTED and p.reason == WHY_PATH and p.dev_max_mm == pytest.approx(2.5)
    assert p.frame(10.7) is None  # the operator's (neutral) input from here


def test_a_limit_the_plan_did_not_meet_aborts_it_and_one_it_met_does_not():
    p = _loaded(flags_at=0.8)
    p.check(_row(10.8, 0.08, flags=2.0))  # planned: the same limit at the same time
    assert p.state == RUNNING
    p.check(_row(11.2, 0.12, flags=2.0))  # a limit where the plan met none
    assert p.state == ABORTED and p.reason == WHY_LIMIT


def test_the_estop_a_reset_and_a_cancel_end_a_plan_under_way():
    p = _loaded()
    p.estop()
    assert p.state == ABORTED and p.reason == WHY_ESTOP
    p = _loaded()
    p.cancel()
    assert p.state == ABORTED and p.reason == WHY_CANCEL
    p = _loaded()
    p.load(pack(np.zeros((0, FRAME_W)), np.zeros((0, 6)), 0.0, 7), 10.5)  # the ground's cancel
    assert p.state == ABORTED and p.reason == WHY_CANCEL


def test_a_plan_longer_than_the_block_is_refused():
    frames, path = _plan()
    assert pack(frames, path, 0.005, 1).shape == (PLAN_SIZE,)
    with pytest.raises(ValueError, match="at most"):
        pack(np.zeros((MAX_FRAMES + 1, FRAME_W)), path, 0.005, 1)
