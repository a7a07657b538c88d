"""Every shipped task completed by a scripted operator on the sim plant (closed on what
the page shows, at the pad's rate), and failed by one that runs out of time; the
physics behind the damp task: the hand-made momentum law quiets the base faster than
its own damping, and the wrong sign rings it."""

from __future__ import annotations

import pytest

from server.tools.scripted import OPERATORS, Drill, damper, idle, smooth
from server.training.tasks import load_tasks

TASKS = load_tasks()


@pytest.mark.parametrize("name", sorted(TASKS))
def test_each_shipped_task_is_completed_by_its_scripted_operator(name):
    task = TASKS[name]
    res = Drill(task, OPERATORS[task.kind]()).run()
    assert res["completed"], res
    assert res["time_s"] < task.time_limit_s
    assert 30.0 <= res["total"] <= 100.0, res
    assert res["stalls"] == 0 and res["limit_hits"] == 0 and res["estops"] == 0, res
    if task.kind == "singularity":
        assert res["passes"] >= task.passes
    if task.kind == "quiet-transport":
        assert res["base_peak_m"] <= task.base_bound_m


@pytest.mark.parametrize("name", sorted(TASKS))
def test_each_shipped_task_is_failed_by_an_operator_who_runs_out_of_time(name):
    task = TASKS[name]
    # a base left to itself quiets by its own damping: the damp task's failing operator
    # is the one who pumps it (the momentum law with the wrong sign)
    op = smooth(damper(-30.0)) if task.kind == "damp" else idle()
    res = Drill(task, op).run()
    assert not res["completed"] and "time limit" in res["reason"], res
    assert res["time_s"] == pytest.approx(task.time_limit_s, abs=0.03)
    assert res["total"] <= 40.0 * res["progress"]


def test_damping_by_hand_beats_the_beams_own_damping():
    task = TASKS["damp-by-hand"]
    by_hand = Drill(task, OPERATORS["damp"]()).run()
    alone = Drill(task, idle()).run()
    assert alone["completed"]  # ζ = 0.04: 3 mm decays under 0.3 mm in about 5 s
    assert by_hand["time_s"] < 0.7 * alone["time_s"], (by_hand["time_s"], alone["time_s"])
    assert by_hand["total"] > alone["total"]
