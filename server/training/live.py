"""A training attempt in the console (SPEC §13): the task's modes and a reset home, a
countdown, then its own recording (split from the session's) scored as it is
written; at the end the recording is closed, scored again from its file (what
`trep score` does: the same result) and written to the database.

States: countdown → running → done | failed.  DELETE abandons one (it fails, and is
kept like any other: every attempt is in the database)."""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from server.errors import ConfigError, TrepError
from server.ground.link import LinkConfig
from server.plant.sim import load_model
from server.training.attempt import COUNTDOWN_S, LiveAttempt
from server.training.db import PENDING_FILE, DatabaseError, TrainingDB, database_url
from server.training.score import score_recording
from server.training.tasks import Task, load_tasks, task_from


class TrainingSettings(Protocol):
    """What training reads of the console's settings."""

    tasks: Path | None
    db: str | None
    recordings: Path
    model: str
    plant: str


class TrainingHost(Protocol):
    """What an attempt uses of the console that runs it: its session (recorder, store,
    control, link), its modes and resets, its events and its replays.  Handed in by
    the console, so training never imports it back."""

    settings: Any
    control: Any
    recorder: Any
    store: Any
    link: Any
    player: Any
    preset: str | None
    links_u: int

    def event(self, kind: str, text: str, level: Any = "info", **data: Any) -> None: ...

    def change_modes(self, *args: Any, **kwargs: Any) -> Any: ...

    def set_link(self, cfg: Any, source: str) -> Any: ...

    def split(self, source: str, **meta: Any) -> tuple[str, str]: ...

    def reset(self, source: str) -> None: ...

    def disturb(self, dx_b: float, source: str) -> None: ...

    async def start_replay(self, *args: Any, **kwargs: Any) -> dict[str, Any]: ...


log = logging.getLogger(__name__)

TrainingParts = tuple[dict[str, Task], TrainingDB | None, str | None]
POLL_S = 0.05


class TrainingBusyError(TrepError):
    """An attempt cannot start (or be abandoned) now; the message says why."""


def open_training(settings: TrainingSettings) -> TrainingParts:
    """The tasks and the database, as `trep serve` starts: a bad task file or an
    unreachable --db is a TrepError (exit 2).  The default SQLite file failing (an
    unwritable recordings folder) leaves training off, with the reason, the console
    running: (tasks, None, why)."""
    tasks = load_tasks(settings.tasks)
    url = database_url(settings.db, settings.recordings)
    try:
        db = TrainingDB(url, settings.recordings / PENDING_FILE).open()
    except DatabaseError as exc:
        if settings.db is not None:
            raise
        log.error("training is off: %s", exc)
        return tasks, None, str(exc)
    return tasks, db, None


class Training:
    """The console's training: its tasks, its database, the current attempt."""

    def __init__(
        self,
        console: TrainingHost,
        tasks: dict[str, Task],
        db: TrainingDB | None,
        off: str | None = None,
    ) -> None:
        self.console, self.tasks, self.db, self.off = console, tasks, db, off
        self.current: LiveAttempt | None = None
        self._runner: asyncio.Task | None = None
        self._restoring: asyncio.Task | None = None
        console.recorder.listeners.append(self._on_rows)

    def _on_rows(self, rec_id: str, rows: NDArray[np.float64]) -> None:
        a = self.current
        if a is not None:
            a.on_rows(rec_id, rows)

    def task_list(self) -> list[dict[str, Any]]:
        return [t.summary() for t in self.tasks.values()]

    def running(self) -> LiveAttempt | None:
        """The attempt under way (in its countdown or running), if any."""
        a = self.current
        return a if a is not None and a.state in ("countdown", "running") else None

    def drawn(self) -> dict[str, Any] | None:
        """The targets to draw (3D view, Foxglove) while an attempt runs: all of them,
        the step's to reach now, how many come before it (reached)."""
        a = self.running()
        if a is None:
            return None
        steps, step = a.scorer.steps, a.scorer.step
        now = steps[step] if step < len(steps) else []
        return {
            "targets": [t.model_dump(exclude={"step"}) for t in a.task.targets],
            "now": now,
            "reached": now[0] if now else len(a.task.targets),
        }

    def locked(self) -> str | None:
        """Why the modes cannot be changed now (an attempt whose preset is locked)."""
        a = self.running()
        if a is not None and a.task.preset_locked:
            return f"the training task '{a.task.name}' locks its modes until it ends"
        return None

    def task(self, name: str) -> Task:
        try:
            return self.tasks[name]
        except KeyError:
            raise KeyError(f"no training task '{name}'; tasks: {', '.join(self.tasks)}") from None

    def database(self) -> TrainingDB:
        if self.db is None:
            raise DatabaseError(self.off or "training is off")
        return self.db

    async def start(self, name: str, operator: str) -> dict[str, Any]:
        c = self.console
        task = self.task(name)
        self.database()
        if (busy := self.running()) is not None:
            raise TrainingBusyError(
                f"an attempt is running ({busy.task.name} by "
                f"{busy.operator}): finish or abandon it first"
            )
        if task.links_u != c.links_u:
            raise ConfigError(
                f"task '{name}' is for the '{task.model}' model ({task.links_u}-link "
                f"upper arm); this console drives a {c.links_u}-link one"
            )
        if task.kind == "damp" and c.settings.plant != "sim":
            raise ConfigError(f"task '{name}' kicks the base: it needs the sim plant")
        snap = c.control.snapshot()
        if snap is None or not c.control.running():
            raise TrainingBusyError("the control process is not running: restart it first")
        if snap["state"].get("estop"):
            raise TrainingBusyError("the arms are e-stopped: reset them first")
        if c.player is not None and c.player.active:
            raise TrainingBusyError("a replay is playing: stop it first")
        if c.recorder.status()["recording"] is None:
            raise TrainingBusyError(
                "nothing is being recorded (see the recording's error): an "
                "attempt is scored from its recording"
            )
        kick = task.kick_velocity(load_model(c.settings.model)) if task.kind == "damp" else 0.0
        # the task's link (half its round trip each way; 0: in the room) for the attempt,
        # the console's own back when it ends
        half = task.link_delay_s / 2
        link = LinkConfig(up_s=half, down_s=half)
        before = c.link.cfg if link != c.link.cfg else None  # (None: left as it is)
        if before is not None:
            try:
                c.set_link(link, "training")
            except RuntimeError as exc:
                raise TrainingBusyError(f"the task's link cannot be set: {exc}") from None
        await c.change_modes(None, task.overrides(), source="training")
        c.preset = task.preset if not task.set else None
        c.reset(f"training ({operator})")
        attempt = LiveAttempt(task, operator, c.control.params.sim.control_dt, link.down_s)
        attempt.link_before = before
        self.current = attempt
        c.event(
            "training",
            f"training: {operator} starts '{task.name}' (countdown)",
            task=task.name,
            operator=operator,
            action="countdown",
        )
        self._runner = asyncio.create_task(self._run(attempt, kick))
        return attempt.status()

    async def _run(self, a: LiveAttempt, kick: float) -> None:
        c = self.console
        try:
            while a.state == "countdown":  # the countdown, and the arms home and armed
                await asyncio.sleep(POLL_S)
                snap = c.control.snapshot()
                home = snap is not None and not snap["state"].get("homing")
                if time.monotonic() - a.t_created >= COUNTDOWN_S and home:
                    break
            if a.state != "countdown":
                return
            # (its recording named after the task and the operator, #35)
            _, rec = c.split(
                f"training ({a.operator})",
                task=a.task.model_dump(mode="json"),
                operator=a.operator,
                name=f"{a.task.name} · {a.operator} · {time.strftime('%H:%M:%S')}",
            )
            a.recording, a.state, a.t_running = rec, "running", time.monotonic()
            if kick:
                c.disturb(kick, f"task {a.task.name}")
            c.event(
                "training",
                f"training: '{a.task.name}' runs ({a.operator})",
                task=a.task.name,
                operator=a.operator,
                action="start",
            )
            while a.state == "running":
                await asyncio.sleep(POLL_S)
                if a.scorer.end is not None:
                    break
                if c.recorder.status()["recording"] != a.recording:
                    a.error = "the attempt's recording ended early (the control process stopped?)"
                    break
            if a.state == "running":
                await self._finish(a)
        except Exception as exc:  # an attempt's failure must never end the console
            log.exception("training attempt failed")
            a.error, a.state = str(exc), "failed"
            self._restore_link(a)

    def _restore_link(self, a: LiveAttempt) -> None:
        """The console's link again after an attempt through the task's: now, or once
        nobody drives (it changes only then)."""
        before, a.link_before = a.link_before, None
        if before is None:
            return
        try:
            self.console.set_link(before, "training")
        except RuntimeError:
            self._restoring = asyncio.create_task(self._restore_later(before))

    async def _restore_later(self, before: LinkConfig) -> None:
        while True:
            await asyncio.sleep(POLL_S)
            with contextlib.suppress(RuntimeError):
                self.console.set_link(before, "training")
                return

    async def _finish(self, a: LiveAttempt, abandoned: bool = False) -> None:
        try:
            await self._score_and_store(a, abandoned)
        finally:
            self._restore_link(a)

    async def _score_and_store(self, a: LiveAttempt, abandoned: bool) -> None:
        c = self.console
        rec = a.recording
        if rec is not None and c.recorder.status()["recording"] == rec:
            with contextlib.suppress(TrepError):
                c.split(f"training ({a.operator}) ended")
        a.all_rows()
        if rec is not None:
            result = await asyncio.to_thread(score_recording, c.store, rec, a.task)
            with a.lock:
                live = a.scorer.result()
            if _figures(live) != _figures(result):  # (the same rows: never expected)
                log.error("training: the live score of %s differs from its recording's", rec)
        else:  # abandoned in its countdown: nothing was recorded
            with a.lock:
                result = a.scorer.result()
        if abandoned and not result["completed"]:
            result["reason"] = "abandoned by the operator"
        result["recording"] = rec
        state = "done" if result["completed"] else "failed"
        row = {
            "uid": a.uid,
            "task": a.task.name,
            "kind": a.task.kind,
            "model": a.task.model,
            "operator": a.operator,
            "started_at": a.started_at.isoformat(),
            "finished_at": datetime.now(UTC).isoformat(),
            "state": state,
            "completed": bool(result["completed"]),
            "total": float(result["total"]),
            "time_s": float(result["time_s"]),
            "result": result,
            "recording": rec,
        }
        # (told once it is in the database, or kept for it: a client that sees the end
        # sees where its attempt went)
        a.stored = await asyncio.to_thread(self.database().record, row)
        a.result, a.state = result, state
        c.event(
            "training",
            f"training: {a.operator} {a.state} '{a.task.name}': {result['total']:g}/100",
            task=a.task.name,
            operator=a.operator,
            action=a.state,
            total=result["total"],
            recording=rec,
        )

    async def watch(self, attempt_id: int) -> dict[str, Any]:
        """Replay an attempt from its recording in the console, under its task's modes."""
        if self.running() is not None:
            raise TrainingBusyError("an attempt is running: watch once it ends")
        row = self.database().attempt(attempt_id)
        if row is None:
            raise KeyError(f"no attempt {attempt_id}")
        if row["recording"] is None:
            raise TrainingBusyError(
                f"attempt {attempt_id} has no recording (abandoned before its countdown ended)"
            )
        meta = self.console.store.meta(row["recording"])  # (RecordingError: gone)
        # the task as the attempt ran it (its file may have changed since)
        task = (
            task_from(meta.task, f"recording {row['recording']}'s task")
            if meta.task
            else self.task(row["task"])
        )
        return await self.console.start_replay(
            row["recording"], task.preset, True, task.overrides()
        )

    async def abandon(self) -> dict[str, Any]:
        a = self.running()
        if a is None:
            raise TrainingBusyError("no attempt is running")
        if self._runner is not None:
            self._runner.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await self._runner
        await self._finish(a, abandoned=True)
        return a.status()

    def close(self) -> None:
        for task in (self._runner, self._restoring):
            if task is not None:
                task.cancel()
        if self.db is not None:
            self.db.close()


def _figures(result: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in result.items() if k not in ("state", "recording")}
