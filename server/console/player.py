"""Replay in the console: a recording's applied operator input fed to the live loop
in real time, as if a page were driving (SPEC §7).  The loop's own safety stays in
charge (staleness, e-stop, limits); pages cannot drive while a replay runs."""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Callable
from typing import Any, Literal

import numpy as np

from server.console.supervisor import ControlSupervisor
from server.inputfile import InputTrack, SessionEvent
from server.signals import N_AXES, N_BUTTONS

log = logging.getLogger(__name__)

SEND_S = 0.005  # input cadence: well inside the loop's 100 ms staleness window
HOME_WAIT_S = 30.0  # the longest a replay waits for the arms to reach home
SEQ_BASE = 1 << 40  # far from any page's sequence numbers
NEUTRAL_AXES = [0.0] * N_AXES
NEUTRAL_BUTTONS = [0.0] * N_BUTTONS

State = Literal["playing", "paused", "done", "stopped"]


class Player:
    def __init__(
        self,
        control: ControlSupervisor,
        track: InputTrack,
        recording: str,
        preset: str,
        on_event: Callable[[SessionEvent], None] | None = None,
        dt: float = 0.001,
        on_end: Callable[[Player], None] | None = None,
    ) -> None:
        self.control = control
        self.track = track
        self.recording = recording
        self.preset = preset
        # the recording's own e-stops, resets and mode sets, at their times
        self.on_event = on_event
        self._events = [(e.tick * dt, e) for e in track.events] if on_event else []
        self.on_end = on_end  # once, as it ends (done, stopped, an e-stop)
        self.why = ""  # what stopped it
        self.state: State = "playing"
        self.position = 0.0
        self._seq = SEQ_BASE
        self._task: asyncio.Task[None] | None = None

    @property
    def duration(self) -> float:
        return self.track.duration

    @property
    def ended(self) -> bool:
        """Its task is over (its end told)."""
        return self._task is None or self._task.done()

    @property
    def active(self) -> bool:
        return self.state in ("playing", "paused")

    def status(self) -> dict[str, Any]:
        return {
            "recording": self.recording,
            "preset": self.preset,
            "state": self.state,
            "position_s": round(self.position, 3),
            "duration_s": round(self.duration, 3),
            "progress": round(self.position / self.duration, 4) if self.duration > 0 else 1.0,
        }

    def start(self) -> None:
        self._task = asyncio.create_task(self._run(), name=f"replay {self.recording}")

    def pause(self) -> None:
        if self.state == "playing":
            self.state = "paused"

    def resume(self) -> None:
        if self.state == "paused":
            self.state = "playing"

    def halt(self, why: str) -> None:
        """Stop at once, from synchronous code (an e-stop): the task sees it and ends,
        releasing the input."""
        if self.active:
            self.state, self.why = "stopped", why

    async def stop(self, state: State = "stopped", why: str = "a stop") -> None:
        if self.active:
            self.state, self.why = state, why
        if self._task is not None and self._task is not asyncio.current_task():
            self._task.cancel()
            try:
                await self._task
            except asyncio.CancelledError:
                pass
        self.control.release_input()

    def _send(self, axes: list[float], buttons: list[float]) -> None:
        self._seq += 1
        self.control.send_input(self._seq, 0.0, axes, buttons, connected=True)

    def _homing(self) -> bool:
        snap = self.control.snapshot()
        return bool(snap and snap["state"].get("homing"))

    async def _run(self) -> None:
        t = self.track.t
        axes, buttons = self.track.axes.tolist(), self.track.buttons.tolist()
        # The recording began at home: a replay starts once the arms are back there.
        t_end = time.monotonic() + HOME_WAIT_S
        await asyncio.sleep(0.05)  # the reset reaches the loop first
        while self.active and self._homing() and time.monotonic() < t_end:
            self._send(NEUTRAL_AXES, NEUTRAL_BUTTONS)
            await asyncio.sleep(SEND_S)
        last = time.monotonic()
        try:
            while self.active:
                now = time.monotonic()
                if self.state == "playing":
                    self.position = min(self.position + (now - last), self.duration)
                    while self._events and self._events[0][0] <= self.position:
                        assert self.on_event is not None
                        self.on_event(self._events.pop(0)[1])
                    i = int(np.searchsorted(t, self.position, side="right")) - 1
                    self._send(axes[max(i, 0)], buttons[max(i, 0)])
                    if self.position >= self.duration:
                        self.state = "done"
                        break
                else:  # paused: the deadman let go, the arm comes to rest where it is
                    self._send(NEUTRAL_AXES, NEUTRAL_BUTTONS)
                last = now
                await asyncio.sleep(SEND_S)
        finally:
            if not self.active:
                self.control.release_input()
            log.info("replay of %s %s at %.1f s", self.recording, self.state, self.position)
            end, self.on_end = self.on_end, None
            if end is not None:
                try:
                    end(self)
                except Exception:  # (the input is released; the end's log must not undo it)
                    log.exception("replay of %s: its end failed", self.recording)
