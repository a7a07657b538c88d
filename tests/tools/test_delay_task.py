"""The reach task through a 6 s round trip (SPEC §9 `delay_task_ratio`, §12): with the
phantom the scripted operator drives as if there were no delay (≤ 1.3x the task time
at no delay); on the confirmed robot alone, by move-and-wait, many times slower."""

from __future__ import annotations

from server.tools.delay_task import TARGETS, delay_task
from tests.conftest import report


def test_the_phantom_keeps_the_reach_task_within_1_3x_and_move_and_wait_is_far_slower():
    r = delay_task(6.0)
    report("delay_task", r)
    runs = r["delay_task_runs"]
    assert all(run["reached"] == len(TARGETS) for run in runs.values()), runs
    assert runs["phantom"]["phantom_resyncs"] > 50  # it drove on the phantom
    assert r["delay_task_ratio"] <= 1.3, r
    # waiting out each move's round trip costs several round trips per target
    assert r["delay_task_ratio_move_and_wait"] > 3.0, r
    assert runs["wait"]["task_s"] > runs["phantom"]["task_s"] + len(TARGETS) * 6.0
