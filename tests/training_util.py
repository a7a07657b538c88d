"""A scripted operator closing the loop on a live console (API state, the attempt's
status), for the training tests of the API and of the page."""

from __future__ import annotations

import time
from collections.abc import Callable
from types import SimpleNamespace

import numpy as np

from server.signals import ROW_COLUMNS
from server.tools.scripted import OPERATORS
from server.training.tasks import Task


def operate(task: Task, state: Callable[[], dict], current: Callable[[], dict | None],
            push: Callable[[list[float], bool], None], timeout: float = 90.0) -> dict:  # fmt: skip
    """Drive the attempt of `task` with its kind's scripted operator until it ends;
    `push(axes, deadman)` moves the pad.  The attempt's final status."""
    op = OPERATORS[task.kind]()
    t_end = time.monotonic() + timeout
    while True:
        cur = current()
        assert cur is not None, "no attempt"
        if cur["state"] in ("done", "failed"):
            return cur
        assert time.monotonic() < t_end, f"the attempt did not end in {timeout} s: {cur}"
        if cur["state"] != "running":
            push([0.0] * 4, False)  # the countdown: released, so the loop arms
            time.sleep(0.03)
            continue
        st = state()
        if not (st.get("status") or {}).get("armed", 1):
            # disarmed (a server stall on a loaded machine stops the arms until the
            # deadman is let go once): let go, as an operator does
            push([0.0] * 4, False)
            time.sleep(0.05)
            continue
        row = np.array([float(st.get(c) or 0.0) for c in ROW_COLUMNS])
        sc = cur["score"]
        view = SimpleNamespace(
            task=task,
            scorer=SimpleNamespace(
                step=sc.get("targets_reached") or 0, passes=sc.get("passes") or 0
            ),
            current_targets=lambda cur=cur: [task.targets[i] for i in cur["step_targets"]],
        )
        push(op(row, view), True)
        time.sleep(0.02)
