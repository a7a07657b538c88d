"""A committed plan, onboard (SPEC §12: preview, then commit).

The ground previews a plan on its twin (the operator's pad frames, and the tip path
they make) and sends it up; the loop runs it as its input from the tick it lands on,
under every guard of §10 (limits, e-stop, staleness does not apply: the plan is
onboard), and aborts it to a stop by itself, without waiting for the ground, when
the actual tip leaves the planned path by more than the tolerance, or when a limit
acts that the plan did not meet.  After a plan (done or aborted) the deadman must be
let go once before the operator drives again.

The block the server writes (Exchange.plan): a header (version, frames, path rows,
tolerance m), the frames (t from the plan's start, the pad's axes and buttons), the
path (t, ee_u_x, ee_u_y, ee_l_x, ee_l_y, limit flags), every PATH_DT.
"""

from __future__ import annotations

import math

import numpy as np

from server.signals import N_AXES, N_BUTTONS, ROW_COLUMNS

PLAN_MAX_S = 60.0  # the longest plan (the page's frames at ≤ 60 Hz; the path every 10 ms)
PATH_DT = 0.01
FRAME_W = 1 + N_AXES + N_BUTTONS
PATH_W = 6
MAX_FRAMES = 4000
MAX_PATH = round(PLAN_MAX_S / PATH_DT) + 101  # (and the stop after the last frame)
HEADER = 4
PLAN_SIZE = HEADER + MAX_FRAMES * FRAME_W + MAX_PATH * PATH_W
LIMIT_WINDOW_S = 0.05  # a limit the plan met within this of the same time is no surprise

IDLE, RUNNING, DONE, ABORTED = 0, 1, 2, 3
STATE_NAMES = {IDLE: "idle", RUNNING: "running", DONE: "done", ABORTED: "aborted"}
WHY_NONE, WHY_PATH, WHY_LIMIT, WHY_ESTOP, WHY_CANCEL = 0, 1, 2, 3, 4

_C = {n: i for i, n in enumerate(ROW_COLUMNS)}
_EE = [_C["ee_u_x"], _C["ee_u_y"], _C["ee_l_x"], _C["ee_l_y"]]
_FLAGS = _C["limit_flags"]


def pack(frames: np.ndarray, path: np.ndarray, tolerance_m: float, version: int) -> np.ndarray:
    """The block of one plan; `frames` (n × FRAME_W), `path` (m × PATH_W). An empty
    `frames` cancels the plan under way."""
    if len(frames) > MAX_FRAMES or len(path) > MAX_PATH:
        raise ValueError(f"a plan holds at most {MAX_FRAMES} frames and {PLAN_MAX_S:g} s")
    block = np.zeros(PLAN_SIZE)
    block[:HEADER] = (version, len(frames), len(path), tolerance_m)
    block[HEADER : HEADER + frames.size] = frames.ravel()
    start = HEADER + MAX_FRAMES * FRAME_W
    block[start : start + path.size] = path.ravel()
    return block


class OnboardPlan:
    """The loop's side: `load` a block, then each tick `frame` (the input to use, or
    None: the operator's) and `check` (the row against the path)."""

    def __init__(self) -> None:
        self.state, self.reason, self.version = IDLE, WHY_NONE, 0
        self.dev_mm = self.dev_max_mm = 0.0
        self.t0 = 0.0
        self.frames = np.zeros((0, FRAME_W))
        self.path = np.zeros((0, PATH_W))
        self.tol = 0.005

    def load(self, block: np.ndarray, t: float) -> None:
        version, n, m, tol = (int(block[0]), int(block[1]), int(block[2]), float(block[3]))
        self.version = version
        if n == 0:  # a cancel
            if self.state == RUNNING:
                self._abort(WHY_CANCEL)
            return
        self.frames = block[HEADER : HEADER + n * FRAME_W].reshape(n, FRAME_W).copy()
        start = HEADER + MAX_FRAMES * FRAME_W
        self.path = block[start : start + m * PATH_W].reshape(m, PATH_W).copy()
        self.tol = tol
        self.t0 = t
        self.state, self.reason, self.dev_mm, self.dev_max_mm = RUNNING, WHY_NONE, 0.0, 0.0

    @property
    def running(self) -> bool:
        return self.state == RUNNING

    def frame(self, t: float) -> tuple[list[float], list[float]] | None:
        """The plan's pad at session time t: the newest frame by then (the ground
        ends a plan with a neutral frame: the stop it planned) until its path ends."""
        if self.state != RUNNING:
            return None
        tr = t - self.t0
        if tr > self.path[-1, 0]:
            self.state = DONE
            return None
        i = int(np.searchsorted(self.frames[:, 0], tr, side="right")) - 1
        if i < 0:
            return [0.0] * N_AXES, [0.0] * N_BUTTONS
        f = self.frames[i]
        return f[1 : 1 + N_AXES].tolist(), f[1 + N_AXES :].tolist()

    def check(self, row: np.ndarray) -> None:
        """The tick's row against the path at its time: too far off, or a limit the
        plan did not meet, aborts the plan (the arm then stops: the loop's input
        goes neutral and the deadman must be let go once)."""
        if self.state != RUNNING:
            return
        tr = row[_C["t"]] - self.t0
        p = self.path
        if not p[0, 0] <= tr <= p[-1, 0]:
            return
        i = min(max(int(np.searchsorted(p[:, 0], tr)), 1), len(p) - 1)
        a, b = p[i - 1], p[i]
        w = 0.0 if b[0] == a[0] else (tr - a[0]) / (b[0] - a[0])
        at = a[1:5] + w * (b[1:5] - a[1:5])
        ee = row[_EE]
        dev = max(
            math.hypot(ee[0] - at[0], ee[1] - at[1]), math.hypot(ee[2] - at[2], ee[3] - at[3])
        )
        self.dev_mm = dev * 1e3
        self.dev_max_mm = max(self.dev_max_mm, self.dev_mm)
        if dev > self.tol:
            self._abort(WHY_PATH)
            return
        if row[_FLAGS]:
            lo = int(np.searchsorted(p[:, 0], tr - LIMIT_WINDOW_S))
            hi = int(np.searchsorted(p[:, 0], tr + LIMIT_WINDOW_S, side="right"))
            if not p[lo:hi, 5].any():
                self._abort(WHY_LIMIT)

    def estop(self) -> None:
        if self.state == RUNNING:
            self._abort(WHY_ESTOP)

    def cancel(self) -> None:
        """A reset (the travel home) ends a plan under way."""
        if self.state == RUNNING:
            self._abort(WHY_CANCEL)

    def _abort(self, why: int) -> None:
        self.state, self.reason = ABORTED, why
