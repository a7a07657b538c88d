"""Scripted operators doing a task on the sim plant, headless (tests, the docs' table of
scores): the loop closed on what the page shows, at the pad's rate, through the
same compiled tick as the console.  The rows come out in a recording's layout, so
the scorer takes them as it takes a recording."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from server.control.controller import Controller
from server.control.exchange import EV_DISTURB, RING_FIELDS
from server.control.gamepad import map_input
from server.control.modelcheck import analytic_model
from server.control.tick import N_COLUMNS, command_numbers, run_ticks
from server.ground.predict import in_process
from server.ground.uplink import Sent
from server.plant.sim import SHIPPED_MODELS, SimConfig, SimPlant
from server.recording.store import I_CMD_LAG, I_EVENTS
from server.signals import N_AXES, N_BUTTONS, ROW_COLUMNS
from server.tools.phantom_errors import before_tick
from server.tools.replay import ReplayConfig
from server.training.score import EE, X_B, Scorer
from server.training.tasks import Task

PAD_S = 0.02  # a page's input every 20 ms
DEADMAN = 4  # LB
# the pad's stick as (axes 0..3): what an operator pushes, given the last row shown
Operator = Callable[[NDArray[np.float64], "Drill"], list[float]]


_COL = {name: i for i, name in enumerate(ROW_COLUMNS)}
SLEW = 0.06  # the most a scripted hand moves the stick per pad frame (full in 0.33 s)


def smooth(op: Operator) -> Operator:
    """An operator whose hand moves the stick at a human rate (no steps)."""
    held = [0.0] * N_AXES

    def push(row: NDArray[np.float64], drill: Drill) -> list[float]:
        want = op(row, drill)
        for i, w in enumerate(want):
            held[i] += max(-SLEW, min(SLEW, w - held[i]))
        return list(held)

    return push


class Drill:
    """One attempt of `task` by `operator`; run() gives the scorer's result."""

    def __init__(self, task: Task, operator: Operator, seed: int = 1) -> None:
        self.task, self.operator = task, operator
        cfg = task.config()
        sim = SimConfig(model_path=SHIPPED_MODELS[task.model], seed=seed)
        self.cfg = ReplayConfig(**cfg.model_dump(), sim=sim)
        self.plant = SimPlant(sim)
        self.plant.configure()
        self.plant.activate()
        self.dt = self.plant.control_dt
        self.ctrl = Controller(self.cfg, self.dt, analytic_model(self.plant.model))
        self.scorer = Scorer(task, self.dt)
        self.rows: list[NDArray[np.float64]] = []

    def run(self, keep_rows: bool = False) -> dict[str, Any]:
        self.seen_step = 0
        if self.task.link_delay_s > 0:
            return self._run_linked(keep_rows)
        n = max(round(PAD_S / self.dt), 1)
        limit = round(self.task.time_limit_s / self.dt) + n
        piece = np.zeros((n, N_COLUMNS))
        last = np.zeros(N_COLUMNS)
        self.plant.read()
        k = 0
        kick = self.task.kind == "damp"
        while k < limit and self.scorer.end is None:
            if kick:
                self.plant.disturb(self.task.kick_velocity(self.plant.model))
            axes = self.operator(last, self) if k else [0.0] * N_AXES
            buttons = [0.0] * N_BUTTONS
            buttons[DEADMAN] = 1.0 if k else 0.0  # let go at the start: the loop arms
            cmd = np.array([command_numbers(map_input(self.cfg.input, axes, buttons))])
            run_ticks(self.plant, self.ctrl, np.zeros(1), cmd, np.zeros(1, dtype=bool), piece, k)
            stored = _as_stored(piece)
            if kick:
                stored[0, I_EVENTS] = EV_DISTURB
                kick = False
            self.scorer.add(stored)
            if keep_rows:
                self.rows.append(stored)
            last = piece[-1].copy()
            self.seen_step = self.scorer.step
            k += n
        return self.scorer.result()

    def _run_linked(self, keep_rows: bool) -> dict[str, Any]:
        """Through the task's link (half its round trip each way, SPEC §12): the
        operator's input lands d_up later; the page shows the phantom (the console's
        Phantom and twin), predicted from the state of d_down ago with the inputs
        sent since, and the attempt's progress as it came down.  An operator that
        does not look (`looks = False`) is spared the phantom's cost."""
        up = down = self.task.link_delay_s / 2
        dt, per = self.dt, max(round(PAD_S / self.dt), 1)
        frames = round(self.task.time_limit_s / PAD_S) + 1
        rows = np.zeros((frames * per, N_COLUMNS))
        pres = np.zeros((frames, len(before_tick(self.ctrl, self.plant))))
        times, cmds = np.zeros(frames), np.zeros((frames, 6))
        halts = np.zeros(frames, dtype=np.bool_)
        steps = np.zeros(frames, dtype=np.int64)  # the scorer's step after each frame
        phantom, clock = in_process(SHIPPED_MODELS[self.task.model], dt, self.task.config())
        looks = getattr(self.operator, "looks", True)
        self.plant.read()
        for f in range(frames):
            t = clock[0] = f * PAD_S
            k = f * per
            pres[f] = before_tick(self.ctrl, self.plant)  # onboard, with what has landed
            out = rows[k : k + per]
            run_ticks(self.plant, self.ctrl, times[:f], cmds[:f], halts[:f], out, k)
            stored = _as_stored(out)
            self.scorer.add(stored)
            if keep_rows:
                self.rows.append(stored)
            steps[f] = self.scorer.step
            if self.scorer.end is not None:
                break
            # the ground: what came down (before the attempt, the robot at rest at
            # home: the countdown ran a round trip at least), and the phantom on it
            seen = max(round((t - down) / PAD_S), 0)
            self.seen_step = int(steps[seen])
            view = rows[seen * per].copy()
            if looks and f:
                status = {"heartbeat_ns": seen * PAD_S * 1e9, "armed": 1.0}
                phantom.step({"row": view, "pre": pres[seen], "status": status}, up, dt)
                for name, v in (phantom.latest or {}).items():
                    if name in _COL:
                        view[_COL[name]] = v
            axes = self.operator(view, self) if f else [0.0] * N_AXES
            buttons = [0.0] * N_BUTTONS
            buttons[DEADMAN] = 1.0 if f else 0.0  # let go at the start: the loop arms
            c = command_numbers(map_input(self.cfg.input, axes, buttons))
            times[f], cmds[f] = t + up, c
            phantom.note_sent(Sent(t + up, tuple(c), False, bool(f)))
        return self.scorer.result()

    def current_targets(self):
        """The targets of the step to reach now, as the page has been told (none once
        all are reached)."""
        steps = self.scorer.steps
        return (
            [self.task.targets[i] for i in steps[self.seen_step]]
            if self.seen_step < len(steps)
            else []
        )


def _as_stored(rows: np.ndarray) -> np.ndarray:
    """Tick rows laid out as a recording stores them: no input, no box (io_cmd_lag NaN)."""
    stored = np.zeros((len(rows), len(ROW_COLUMNS) + len(RING_FIELDS)))
    stored[:, : len(ROW_COLUMNS)] = rows[:, : len(ROW_COLUMNS)]
    stored[:, I_CMD_LAG] = np.nan
    return stored


def _stick(err: float, gain: float) -> float:
    """A proportional push, out of the pad's deadzone, within full deflection."""
    v = max(-1.0, min(1.0, gain * err))
    return 0.0 if abs(err) < 1e-4 else math.copysign(max(abs(v), 0.12), v)


def reacher(gain: float = 25.0) -> Operator:
    """Straight at each target, slowing as it nears (and at rest inside its middle)."""

    def push(row: NDArray[np.float64], drill: Drill) -> list[float]:
        axes = [0.0] * N_AXES
        for t in drill.current_targets():
            ix, iy = EE[t.arm]
            ex, ey = t.x - row[ix], t.y - row[iy]
            if math.hypot(ex, ey) < 0.3 * t.r:
                continue
            a = 0 if t.arm == "u" else 2
            axes[a], axes[a + 1] = _stick(ex, gain), -_stick(ey, gain)  # (+y is down)
        return axes

    return push


def passer(gain: float = 25.0) -> Operator:
    """A singularity task's: the first target, then straight out along the arm through
    the stretched posture until the passes are made, then the last target."""
    reach = reacher(gain)

    def push(row: NDArray[np.float64], drill: Drill) -> list[float]:
        s = drill.scorer
        if s.step >= 1 and s.passes < drill.task.passes:
            ix, iy = EE["u"]
            r = math.hypot(row[ix], row[iy]) or 1.0
            return [0.3 * row[ix] / r, -0.3 * row[iy] / r, 0.0, 0.0]
        return reach(row, drill)

    return push


def damper(gain: float = 30.0, work_y: float = 0.15) -> Operator:
    """A damp task's: the upper tip moved along x with the base's swing (its reaction
    pushes the base back: what the page's x_b shows, its velocity by difference), the
    momentum law by hand; first in to `work_y`, off the stretched home, where SC can
    move the tip sideways at all (§4.1: at the singularity it only bends the elbow)."""
    state: dict[str, float | None] = {"x": None}

    def push(row: NDArray[np.float64], drill: Drill) -> list[float]:
        x = row[X_B]
        prev = state["x"]
        v = 0.0 if prev is None else (x - prev) / PAD_S
        state["x"] = x
        _, iy = EE["u"]
        return [max(-1.0, min(1.0, gain * v)), -_stick(work_y - row[iy], 25.0), 0.0, 0.0]

    return push


def idle() -> Operator:
    """Does nothing: the attempt runs out of time (or the base decays by itself)."""

    def push(row: NDArray[np.float64], drill: Drill) -> list[float]:
        return [0.0] * N_AXES

    push.looks = False  # type: ignore[attr-defined]
    return push


OPERATORS: dict[str, Callable[[], Operator]] = {
    "reach": lambda: smooth(reacher()),
    "quiet-transport": lambda: smooth(reacher(8.0)),
    "singularity": lambda: smooth(passer()),
    "damp": lambda: smooth(damper(100.0)),
    "dual": lambda: smooth(reacher()),
}
