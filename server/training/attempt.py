"""An attempt under way (training/live.py runs it): its live score, from the rows as
they come down to the ground, and what the panel shows of it."""

from __future__ import annotations

import math
import os
import threading
import time
from collections import deque
from datetime import UTC, datetime
from typing import Any

import numpy as np
from numpy.typing import NDArray

from server.ground.link import LinkConfig
from server.signals import ROW_COLUMNS
from server.training.score import Scorer
from server.training.tasks import Task

_T = ROW_COLUMNS.index("t")  # (the recorder's rows begin with the §8.2 columns)
COUNTDOWN_S = 3.0


class LiveAttempt:
    """An attempt under way.  Its live score is what the ground has seen: through the
    task's link, each row counts once it has come down (`down_s` after it was
    recorded onboard), so the panel, the targets drawn and the attempt's end follow
    the state the trainee sees; the result, from the whole recording, is the same."""

    def __init__(self, task: Task, operator: str, dt: float, down_s: float = 0.0) -> None:
        self.task, self.operator = task, operator
        self.down_s = down_s
        self._arrived: deque[NDArray[np.float64]] = deque()  # recorded, not yet come down
        self.uid = os.urandom(8).hex()
        self.state = "countdown"
        self.t_created = time.monotonic()
        self.started_at = datetime.now(UTC)
        self.t_running: float | None = None
        self.recording: str | None = None
        self.scorer = Scorer(task, dt)
        self.lock = threading.Lock()  # the recorder thread adds rows; the server reads
        self.result: dict[str, Any] | None = None
        self.stored: bool | None = None
        self.error: str | None = None
        self.link_before: LinkConfig | None = None  # the console's link, back at the end

    def on_rows(self, rec_id: str, rows: NDArray[np.float64]) -> None:
        if rec_id == self.recording and self.state == "running":
            with self.lock:
                self._arrived.append(rows)
                self._come_down(float(rows[-1, _T]) - self.down_s)

    def all_rows(self) -> None:
        """The attempt is over: every row it recorded counts."""
        with self.lock:
            self._come_down(math.inf)

    def _come_down(self, until: float) -> None:
        """The scorer fed the rows recorded onboard up to `until` (session time)."""
        while self._arrived:
            rows = self._arrived[0]
            n = int(np.searchsorted(rows[:, _T], until, side="right"))
            if n:
                self.scorer.add(rows[:n])
            if n < len(rows):
                self._arrived[0] = rows[n:]
                return
            self._arrived.popleft()

    def status(self) -> dict[str, Any]:
        task = self.task
        with self.lock:
            live = self.scorer.live()
            step = self.scorer.step
        steps = self.scorer.steps
        now = time.monotonic()
        countdown = (
            max(0.0, COUNTDOWN_S - (now - self.t_created)) if self.state == "countdown" else 0.0
        )
        return {
            "uid": self.uid,
            "task": task.name,
            "kind": task.kind,
            "operator": self.operator,
            "state": self.state,
            "countdown_s": round(countdown, 2),
            "elapsed_s": round(live["time_s"], 2) if self.state != "countdown" else 0.0,
            "time_limit_s": task.time_limit_s,
            "targets": [t.model_dump(exclude={"step"}) for t in task.targets],
            "target_index": steps[step][0] if step < len(steps) else None,
            "step_targets": steps[step] if step < len(steps) else [],
            "score": live if self.result is None else self.result,
            "result": self.result,
            "recording": self.recording,
            "stored": self.stored,
            "error": self.error,
        }
