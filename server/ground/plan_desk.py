"""Preview, then commit (SPEC §12): the ground's side of a plan.

In preview the driving page's stick drives only the phantom (the loop is sent the
stick let go, and holds the arm where it is); its frames are the plan.  The plan's
path, and every singularity passed, stall and limit met, come from the twin run
from the confirmed state, under the modes in force and, on request, under other
presets.  Commit sends the frames and the path up the link like a command; onboard
the loop runs them under every guard and aborts them to a stop by itself
(control/plan.py).  The ground follows the plan's state as it comes down.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any, Literal, Protocol

import numpy as np

from server.control.config import ControlConfig
from server.control.modes import preset
from server.control.plan import (
    ABORTED,
    DONE,
    FRAME_W,
    PATH_DT,
    PLAN_MAX_S,
    RUNNING,
    WHY_CANCEL,
    WHY_ESTOP,
    WHY_LIMIT,
    WHY_PATH,
    pack,
)
from server.errors import TrepError
from server.ground.uplink import Sent, command_of
from server.signals import N_AXES, N_BUTTONS

log = logging.getLogger(__name__)

PlanState = Literal["idle", "preview", "sent", "running", "done", "aborted"]
TAIL_S = 1.0  # after the last frame the plan holds on, stick let go: its planned stop
MOVING = 1e-9  # rad/s: a confirmed command above this is an arm in motion


class PlanError(TrepError):
    """A plan request refused (the reason says what to do)."""


class DeskHost(Protocol):
    """What the plan desk uses of the console that holds it: the link to onboard, the
    modes in force, the replay (none may run beside a plan), the phantom, the event
    log.  Handed in, so the ground never imports the console back."""

    control: Any
    config: ControlConfig
    links_u: int
    player: Any
    phantom: Any

    def event(self, kind: str, text: str, level: Any = "info", **data: Any) -> None: ...


class PlanDesk:
    def __init__(self, console: DeskHost) -> None:
        self.c = console
        self.state: PlanState = "idle"
        self.reason = ""
        self.frames: list[tuple[float, list[float], list[float]]] = []
        self.t0 = 0.0  # the preview's start (monotonic)
        self.version = 0  # of the plans sent up
        self.tolerance_mm = 5.0
        self._lock = threading.Lock()
        self._cache: dict[tuple, dict[str, Any]] = {}

    # -- what the page sees -------------------------------------------------------------

    def status(self) -> dict[str, str]:
        return {"state": self.state, "reason": self.reason}

    def _confirmed(self) -> dict[str, Any]:
        snap = self.c.control.shown or self.c.control.snapshot()
        if snap is None or snap.get("pre") is None:
            raise PlanError("the control process is not running: nothing to plan from")
        return snap

    def _at_rest(self, snap: dict[str, Any]) -> bool:
        s = snap["state"]
        return not any(abs(v or 0.0) > MOVING for k, v in s.items() if k.startswith("dq_cmd_"))

    # -- the requests ---------------------------------------------------------------------

    def preview(self, tolerance_mm: float) -> None:
        with self._lock:
            if self.state in ("sent", "running"):
                raise PlanError(f"a plan is {self.state}: cancel it first")
            if self.c.player is not None and self.c.player.active:
                raise PlanError("a recording is being replayed: stop it first")
            snap = self._confirmed()
            if not self._at_rest(snap):
                raise PlanError(
                    "the arm moves: let go of the deadman and let it stop, "
                    "then preview (a plan starts from rest)"
                )
            self.state, self.reason = "preview", "the stick drives the phantom only"
            self.frames, self.t0 = [], time.monotonic()
            self.tolerance_mm = tolerance_mm
            self.c.phantom.phantom.shows_plans(True)
            self._cache.clear()
        self.c.event("plan", f"plan: preview (tolerance {tolerance_mm:g} mm)", action="preview")

    def take(self, axes: list[float], buttons: list[float]) -> None:
        """A frame of the driving page while previewing."""
        t = time.monotonic() - self.t0
        if t > PLAN_MAX_S:
            self.reason = f"the plan is at its {PLAN_MAX_S:g} s limit: commit or cancel it"
            return
        if self.frames and self.frames[-1][1] == axes and self.frames[-1][2] == buttons:
            return  # (the same pad again: the frame in force holds)
        self.frames.append((t, list(axes), list(buttons)))

    def commit(self) -> float | None:
        with self._lock:
            if self.state != "preview" or not self.frames:
                raise PlanError("no plan to commit: press Preview and drive the phantom first")
            snap = self._confirmed()
            if not self._at_rest(snap):
                raise PlanError("the arm moves: a plan is committed only with the arm at rest")
            got = self.path()
            frames = self._frames_array()
            p = got["path"]
            onboard = np.column_stack([p[:, 0], p[:, 1:5], p[:, 5]])
            self.version += 1
            block = pack(frames, onboard, self.tolerance_mm * 1e-3, self.version)
            lands = self.c.control.send_plan(block)
            self.state, self.reason = "sent", "on its way up the link"
            self._show_committed(lands, frames, float(p[-1, 0]))
        self.c.event(
            "plan",
            f"plan {self.version} committed: {len(frames)} frames, {p[-1, 0]:.1f} s",
            action="commit",
            version=self.version,
        )
        return lands

    def cancel(self, source: str) -> None:
        with self._lock:
            if self.state == "preview":
                self.state, self.reason = "idle", f"preview cancelled by {source}"
                self._show_committed()
            elif self.state in ("sent", "running"):
                empty = pack(np.zeros((0, FRAME_W)), np.zeros((0, 6)), 0.0, self.version)
                lands = self.c.control.send_plan(empty)
                if lands is not None:
                    self.c.phantom.phantom.end_plan(lands)
                self.reason = f"cancel sent by {source}"
            else:
                raise PlanError(f"nothing to cancel (the plan is {self.state})")
        self.c.event("plan", f"plan: cancel by {source}", action="cancel")

    def follow(self, status: dict[str, Any] | None) -> None:
        """Each telemetry beat: the plan's state as the confirmed status has it."""
        if status is None or self.state not in ("sent", "running"):
            return
        if int(status.get("plan_version") or 0) != self.version:
            return
        st, why = int(status.get("plan_state") or 0), int(status.get("plan_reason") or 0)
        if st == RUNNING and self.state == "sent":
            self.state, self.reason = "running", "running onboard"
        elif st == DONE:
            self.state, self.reason = "done", "done: the arm followed the plan"
            self.c.event("plan", f"plan {self.version} done", action="done")
        elif st == ABORTED:
            self.state, self.reason = "aborted", self._why(why, status)
            self.c.event(
                "plan",
                f"plan {self.version} aborted onboard: {self.reason}",
                "warn",
                action="abort",
                why=why,
            )

    def _why(self, why: int, status: dict[str, Any]) -> str:
        if why == WHY_PATH:
            dev = float(status.get("plan_dev_mm") or 0.0)
            return (
                f"aborted onboard: the tip left the planned path by {dev:.2f} mm "
                f"(tolerance {self.tolerance_mm:g} mm)"
            )
        return {
            WHY_LIMIT: "aborted onboard: a limit the plan did not meet acted",
            WHY_ESTOP: "aborted: the e-stop",
            WHY_CANCEL: "aborted: cancelled",
        }.get(why, "aborted onboard")

    # -- the path ------------------------------------------------------------------------

    def _frames_array(self) -> np.ndarray:
        out = [[t, *a, *b] for t, a, b in self.frames]
        last = self.frames[-1][0] if self.frames else 0.0
        out.append([last + 1 / 60, *([0.0] * (N_AXES + N_BUTTONS))])  # let go: its stop
        return np.array(out, dtype=np.float64).reshape(len(out), FRAME_W)

    def path(self, preset_name: str | None = None) -> dict[str, Any]:
        """The plan's path and events on the twin, from the confirmed state, under the
        modes in force or `preset_name`'s."""
        if not self.frames:
            raise PlanError("no plan yet: press Preview and drive the phantom")
        cfg = (
            self.c.config
            if preset_name is None
            else ControlConfig(links_u=self.c.links_u, **preset(preset_name, self.c.links_u))
        )
        key = (len(self.frames), preset_name, id(self.c.config))
        if key in self._cache:
            return self._cache[key]
        snap = self._confirmed()
        row, pre = snap["row"], snap["pre"]
        frames = self._frames_array()
        t_k = float(row[0])
        icfg = cfg.input
        cmds = np.array(
            [command_of(icfg, f[1 : 1 + N_AXES], f[1 + N_AXES :], True)[0] for f in frames]
        )
        times = t_k + frames[:, 0]
        dt = self.c.phantom.dt
        n = round((frames[-1, 0] + TAIL_S) / dt)
        worker = self.c.phantom.ensure_worker()
        got = worker.ask(
            "preview",
            cfg.model_dump(mode="json"),
            row,
            pre,
            times,
            cmds,
            np.zeros(len(frames), dtype=np.bool_),
            n,
            round(PATH_DT / dt),
            self.c.phantom.wide_mm * 1e-3,
        )
        self._cache[key] = got
        return got

    def _show_committed(
        self, lands: float | None = None, frames: np.ndarray | None = None, end: float = 0.0
    ) -> None:
        """The phantom is told what will really land: the preview's frames never went
        up (no arguments); a committed plan's land from `lands` on, and it drives until
        its path ends (`end` s after it lands: the stop it planned is its last frame,
        held)."""
        ph = self.c.phantom.phantom
        planned: list[Sent] = []
        if lands is not None and frames is not None:
            icfg = self.c.config.input
            for f in [*frames, [max(end, float(frames[-1][0])), *frames[-1][1:]]]:
                cmd, halt, deadman = command_of(icfg, f[1 : 1 + N_AXES], f[1 + N_AXES :], True)
                planned.append(Sent(lands + float(f[0]), cmd, halt, deadman, planned=True))
        ph.rewrite(self.t0, planned)
        ph.shows_plans(False)
