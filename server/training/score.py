"""A training attempt's score, from its recording alone (SPEC §13): the console feeds
the rows as they are recorded (live), `trep score` reads them from the file; the
same rows give the same result, however they were cut into pieces.

start (Scorer(task, dt)) → add(rows)… → result().  `rows` are a recording's stored
rows (ROW_COLUMNS, then the loop's applied input and EV_* bits).  Two passes:
- the task's state, row by row as they come (the targets reached, a failure, the
  end): what the page shows live;
- the figures, over whole blocks of BLOCK rows cut at the attempt's end, so their
  float sums do not depend on how the rows arrived.

The total (docs/training.md):
  quality = weighted mean of T (time), E (path efficiency), B (base), S (smoothness)
            with weights 0.25, 0.15, 0.35, 0.25 (a damp task: 0.5, –, 0.35, 0.15)
  total   = 100·quality (completed) or 40·progress·quality (not), minus 5 per limit
            hit, stall and sign-mismatch episode and 20 per e-stop, within 0..100.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from server.control.exchange import EV_DISTURB
from server.control.limits import LIMIT_POSITION
from server.recording.store import I_EVENTS, RecordingError, RecordingStore, iter_ticks
from server.signals import ROW_COLUMNS
from server.training.tasks import Task, task_from

Array = NDArray[np.float64]

BLOCK = 4000  # rows per step of the figures (a whole number of jerk samples)
JERK_EVERY = 20  # the command's jerk from every 20th row (50 Hz): the pad's own rate
WEIGHTS = {"time": 0.25, "efficiency": 0.15, "base": 0.35, "smooth": 0.25}
# a damp task is about how fast the base is quiet (and keeping still scores no smoothness)
DAMP_WEIGHTS = {"time": 0.5, "efficiency": 0.0, "base": 0.35, "smooth": 0.15}
PENALTY = {"limit_hits": 5.0, "stalls": 5.0, "sign_mismatches": 5.0, "estops": 20.0}
INCOMPLETE = 40.0  # the most an attempt that did not complete can score
SING_BAND = 0.02  # a 3-link arm passes its stretched posture through |det J| < 2 % of l²

_C = {c: i for i, c in enumerate(ROW_COLUMNS)}
EE = {"u": (_C["ee_u_x"], _C["ee_u_y"]), "l": (_C["ee_l_x"], _C["ee_l_y"])}
CMD = {"u": (_C["cmd_u_x"], _C["cmd_u_y"]), "l": (_C["cmd_l_x"], _C["cmd_l_y"])}
X_B, DET_U, ESTOP = _C["x_b"], _C["det_j_u"], _C["estop"]
STALL, MISMATCH = (_C["stall_u"], _C["stall_l"]), (_C["mismatch_u"], _C["mismatch_l"])
LIMITS = _C["limit_flags"]
# a limit hit: a joint driven into its range limit (the speed and acceleration limits
# shape every fast start and every pass near a singularity: not a hit)
LIMIT_HIT = LIMIT_POSITION


class Scorer:
    def __init__(self, task: Task, dt: float) -> None:
        self.task, self.dt = task, dt
        self.steps = task.steps()
        self.arms = sorted({t.arm for t in task.targets}) or ["u"]
        self.dwell = max(round(task.dwell_s / dt), 1)
        self.limit_rows = round(task.time_limit_s / dt)
        # the task's state
        self.rows = 0  # rows seen
        self.end: int | None = None  # the row the attempt ended at (exclusive)
        self.completed = False
        self.reason: str | None = None
        self.step = 0
        self.run = 0  # consecutive rows the current step's targets have been held
        self.passes = 0
        self.grace = round(task.grace_s / dt)
        self._bad_run = 0  # consecutive rows stalled or mismatched (singularity)
        self._sign = 0.0  # the upper arm's last non-zero sign of det J (2 links)
        self._in_band = False  # (3 links) inside the singular band
        self.kicked: int | None = None  # the row the base was kicked at (damp)
        self.start_pos: dict[str, tuple[float, float]] = {}
        self.reached: list[tuple[int, dict[str, tuple[float, float]]]] = []  # (row, tips)
        # the figures
        self._carry: Array | None = None
        self._done_rows = 0  # rows the figures have taken (a multiple of BLOCK until the end)
        self.peak = 0.0
        self.sq_sum = 0.0
        self.path = 0.0
        self.jerk_sq = 0.0
        self.jerk_n = 0
        self.counts = dict.fromkeys(PENALTY, 0)
        self._prev: dict[str, bool] = dict.fromkeys(PENALTY, False)
        self._last_ee: Array | None = None
        self._cmd_hist: list[Array] = []  # the last two jerk samples of the command

    # -- input ------------------------------------------------------------------------

    def add(self, rows: Array) -> None:
        """The next rows of the attempt's recording."""
        if not len(rows):
            return
        if self.end is None:
            self._state(rows)
        self.rows += len(rows)
        rows = rows if self._carry is None else np.concatenate((self._carry, rows))
        self._carry = None
        stop = len(rows) if self.end is None else max(0, min(len(rows), self.end - self._done_rows))
        whole = stop - stop % BLOCK
        for k in range(0, whole, BLOCK):
            self._figures(rows[k : k + BLOCK])
        if whole < stop:
            self._carry = rows[whole:stop].copy()

    @property
    def state(self) -> str:
        if self.end is None:
            return "running"
        return "done" if self.completed else "failed"

    # -- the task's state, row by row --------------------------------------------------

    def _state(self, rows: Array) -> None:
        task, steps = self.task, self.steps
        ee = {a: rows[:, list(EE[a])] for a in ("u", "l")}
        if not self.start_pos:
            self.start_pos = {a: (float(ee[a][0, 0]), float(ee[a][0, 1])) for a in ("u", "l")}
        xb = np.abs(rows[:, X_B])
        det = rows[:, DET_U]
        kicks = np.flatnonzero(rows[:, I_EVENTS].astype(np.int64) & EV_DISTURB)
        bad = (
            (rows[:, STALL[0]] != 0)
            | (rows[:, STALL[1]] != 0)
            | (rows[:, MISMATCH[0]] != 0)
            | (rows[:, MISMATCH[1]] != 0)
        )
        # each step's targets held: one boolean per row
        held = []
        for idx in steps:
            ok = np.ones(len(rows), dtype=bool)
            for i in idx:
                t = task.targets[i]
                ok &= np.hypot(ee[t.arm][:, 0] - t.x, ee[t.arm][:, 1] - t.y) <= t.r
            held.append(ok)
        for j in range(len(rows)):
            i = self.rows + j
            if i >= self.limit_rows:
                self._finish(i, False, f"the time limit ({task.time_limit_s:g} s) passed")
                return
            if task.kind == "quiet-transport" and xb[j] > task.base_bound_m:  # type: ignore[operator]
                self._finish(
                    i + 1,
                    False,
                    f"|x_b| went over {task.base_bound_m * 1e3:g} mm "  # type: ignore[operator]
                    f"({xb[j] * 1e3:.3f} mm at {i * self.dt:.2f} s)",
                )
                return
            if task.kind == "singularity" and self.step >= 1:  # (home is singular: from T1)
                self._bad_run = self._bad_run + 1 if bad[j] else 0
                if self._bad_run > self.grace:
                    what = (
                        "a stall" if rows[j, STALL[0]] or rows[j, STALL[1]] else "a sign mismatch"
                    )
                    self._finish(
                        i + 1,
                        False,
                        f"{what} held {task.grace_s:g} s at "
                        f"{i * self.dt:.2f} s: let go of the stick when the tip "
                        "turns back",
                    )
                    return
                self._count_pass(float(det[j]))
            if task.kind == "damp":
                if self.kicked is None:
                    if j in kicks:
                        self.kicked = i
                    continue
                self.run = self.run + 1 if xb[j] <= task.base_bound_m else 0  # type: ignore[operator]
                if self.run >= self.dwell:
                    self._finish(i + 1, True, None)
                    return
                continue
            last = self.step == len(steps) - 1
            if last and task.kind == "singularity" and self.passes < task.passes:
                self.run = 0  # the last target counts only after the passes
                continue
            self.run = self.run + 1 if held[self.step][j] else 0
            if self.run >= self.dwell:
                self.reached.append(
                    (i + 1, {a: (float(ee[a][j, 0]), float(ee[a][j, 1])) for a in ("u", "l")})
                )
                self.step += 1
                self.run = 0
                if self.step == len(steps):
                    self._finish(i + 1, True, None)
                    return

    def _count_pass(self, det: float) -> None:
        """A pass through the stretched posture: det J changes sign (2 links), or the
        arm goes into the singular band and out again (3 links, whose det_j_u ≥ 0)."""
        if self.task.links_u == 2:
            s = math.copysign(1.0, det) if det != 0.0 else 0.0
            if s != 0.0:
                if self._sign != 0.0 and s != self._sign:
                    self.passes += 1
                self._sign = s
            return
        inside = abs(det) < SING_BAND * 0.01  # l² = 0.01 m² for the 0.1 m links
        if self._in_band and not inside:
            self.passes += 1
        self._in_band = inside

    def _finish(self, end: int, completed: bool, reason: str | None) -> None:
        self.end, self.completed, self.reason = end, completed, reason

    # -- the figures, over whole blocks --------------------------------------------------

    def _figures(self, b: Array) -> None:
        self._done_rows += len(b)
        x = b[:, X_B]
        self.peak = max(self.peak, float(np.max(np.abs(x))))
        self.sq_sum += float(np.sum(x * x))
        ee = np.concatenate([b[:, list(EE[a])] for a in self.arms], axis=1)
        path = ee if self._last_ee is None else np.concatenate((self._last_ee[None], ee))
        d = np.diff(path, axis=0)
        self.path += float(
            sum(np.sum(np.hypot(d[:, 2 * k], d[:, 2 * k + 1])) for k in range(len(self.arms)))
        )
        self._last_ee = ee[-1].copy()
        flags = {
            "limit_hits": (b[:, LIMITS].astype(np.int64) & LIMIT_HIT) != 0,
            "stalls": (b[:, STALL[0]] != 0) | (b[:, STALL[1]] != 0),
            "sign_mismatches": (b[:, MISMATCH[0]] != 0) | (b[:, MISMATCH[1]] != 0),
            "estops": b[:, ESTOP] != 0,
        }
        for k, f in flags.items():  # episodes: rising edges
            before = np.concatenate(([self._prev[k]], f[:-1]))
            self.counts[k] += int(np.count_nonzero(f & ~before))
            self._prev[k] = bool(f[-1])
        # the commanded tip velocity's jerk, sampled on rows whose index is a multiple
        # of JERK_EVERY (blocks start on one): second differences of velocity / dt²
        first = (-(self._done_rows - len(b))) % JERK_EVERY
        cmd = np.concatenate([b[first::JERK_EVERY, list(CMD[a])] for a in self.arms], axis=1)
        hist = np.concatenate([*self._cmd_hist, cmd]) if self._cmd_hist else cmd
        if len(hist) >= 3:
            h = JERK_EVERY * self.dt
            j = (hist[2:] - 2 * hist[1:-1] + hist[:-2]) / (h * h)
            self.jerk_sq += float(np.sum(j * j))
            self.jerk_n += len(j)
        self._cmd_hist = [hist[-2:]] if len(hist) >= 2 else [hist]

    # -- the result ---------------------------------------------------------------------

    def live(self) -> dict[str, Any]:
        """The score so far (while running: from the rows seen; the final figures once
        the attempt ended and result() was called)."""
        return self._result(final=False)

    def result(self) -> dict[str, Any]:
        """The attempt's result: call once every row of its recording was added.  An
        attempt whose recording ended before it did (abandoned, stopped) failed."""
        if self.end is None:
            self._finish(self.rows, False, "the attempt was abandoned before it ended")
        if self._carry is not None and len(self._carry):
            self._figures(self._carry[: self.end - self._done_rows])
            self._carry = None
        return self._result(final=True)

    def _result(self, final: bool) -> dict[str, Any]:
        task = self.task
        n = self.end if self.end is not None else self.rows
        n_fig = max(self._done_rows, 1)
        time_s = (n - (self.kicked or 0)) * self.dt if task.kind == "damp" else n * self.dt
        progress = (
            (1.0 if self.completed else 0.0)
            if task.kind == "damp"
            else self.step / max(len(self.steps), 1)
        )
        straight = self._straight()
        eff = None
        if task.kind != "damp":
            eff = 1.0 if self.path <= 0 else min(1.0, straight / self.path)
        jerk = math.sqrt(self.jerk_sq / self.jerk_n) if self.jerk_n else 0.0
        rms = math.sqrt(self.sq_sum / n_fig)
        peak = self.peak
        if not final and self._carry is not None and len(self._carry):  # (live: so far)
            peak = max(peak, float(np.max(np.abs(self._carry[:, X_B]))))
        parts = {
            "time": 1.0
            if time_s <= task.par_s
            else max(0.0, 1.0 - (time_s - task.par_s) / (task.time_limit_s - task.par_s)),
            "efficiency": eff,
            "base": 0.5 * math.exp(-peak / task.base_ref_m)
            + 0.5 * math.exp(-3.0 * rms / task.base_ref_m),
            "smooth": math.exp(-jerk / task.jerk_ref),
        }
        w = DAMP_WEIGHTS if task.kind == "damp" else WEIGHTS
        used = {k: v for k, v in parts.items() if v is not None}
        quality = sum(w[k] * v for k, v in used.items()) / sum(w[k] for k in used)
        raw = 100.0 * quality if self.completed else INCOMPLETE * progress * quality
        penalty = sum(PENALTY[k] * v for k, v in self.counts.items())
        total = min(100.0, max(0.0, raw - penalty))
        return {
            "task": task.name,
            "total": round(total, 1),
            "completed": self.completed,
            "state": self.state if final or self.end is not None else "running",
            "reason": self.reason,
            "time_s": round(time_s, 3),
            "progress": round(progress, 4),
            "targets_reached": self.step if task.kind != "damp" else None,
            "passes": self.passes if task.kind == "singularity" else None,
            "path_efficiency": None if eff is None else round(eff, 4),
            "path_m": round(self.path, 5),
            "straight_m": round(straight, 5),
            "base_peak_m": peak,
            "base_rms_m": rms,
            "limit_hits": self.counts["limit_hits"],
            "stalls": self.counts["stalls"],
            "sign_mismatches": self.counts["sign_mismatches"],
            "estops": self.counts["estops"],
            "jerk_rms": round(jerk, 4),
            "components": {k: None if v is None else round(v, 4) for k, v in parts.items()},
        }

    def _straight(self) -> float:
        """The shortest travel to the targets reached: from the start (then from where
        each step was reached) to each next target's edge, summed over its arms."""
        total = 0.0
        pos = dict(self.start_pos)
        for s, idx in enumerate(self.steps[: self.step]):
            for i in idx:
                t = self.task.targets[i]
                if t.arm in pos:
                    total += max(0.0, math.hypot(pos[t.arm][0] - t.x, pos[t.arm][1] - t.y) - t.r)
            pos = dict(self.reached[s][1])
        return total


def score_rows(task: Task, dt: float, pieces) -> dict[str, Any]:
    """The result of an attempt's rows, in any pieces."""
    s = Scorer(task, dt)
    for rows in pieces:
        s.add(rows)
    return s.result()


def score_recording(store: RecordingStore, rec_id: str, task: Task | None = None) -> dict[str, Any]:
    """`trep score`: a recorded attempt's result, from its files alone (its task as it
    was then, kept in its meta, unless `task` is given)."""
    meta = store.meta(rec_id)
    if task is None:
        if meta.task is None:
            raise RecordingError(
                f"recording '{rec_id}' is not a training attempt (it names no "
                "task): pass --task FILE|NAME to score it against one"
            )
        task = task_from(meta.task, f"recording {rec_id}'s task")
    if task.links_u != meta.links_u:
        raise RecordingError(
            f"task '{task.name}' is for a {task.links_u}-link upper arm; "
            f"recording '{rec_id}' has {meta.links_u} links"
        )
    pieces = (rows for _, rows in iter_ticks(store.ticks_file(rec_id)))
    out = score_rows(task, meta.control_dt, pieces)
    out["recording"] = rec_id
    return out
