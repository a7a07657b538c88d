"""What the calibration desk (identify/desk.py) uses of the console, as a mixin of
Console: why it is busy, the excitation fed to the loop, the files believed, and the
restart on fitted ones."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from server.console.player import Player
from server.identify.watch import FitWatch
from server.inputfile import InputTrack

AT_REST = 0.02  # rad/s: commands under this move a joint a degree in a second or more


class CalibrationHosting:
    # (the Console's own attributes, which these methods use)
    control: Any
    player: Any
    training: Any
    plan: Any
    lease: Any
    store: Any
    phantom: Any
    fit_watch: Any
    fit_text: str | None
    recorder: Any
    _fit_changed: Any

    def calibration_busy(self) -> str | None:
        """Why a calibration cannot start (or its fit be used) now, if it cannot."""
        snap = self.control.snapshot()
        if snap is None or not self.control.running():
            return "the control process is not running"
        if snap["state"].get("estop"):
            return "the e-stop is on: reset first"
        if self.player is not None and self.player.active:
            return "a recording is being replayed: stop it first"
        if self.training.running() is not None:
            return "a training attempt runs"
        if self.plan.state in ("preview", "sent", "running"):
            return f"a plan is in {self.plan.state}"
        holder = self.lease.holder
        # (a creep under AT_REST, e.g. homing against drive friction, is at rest)
        moving = any(
            abs(v) > AT_REST
            for k, v in snap["state"].items()
            if k.startswith("dq_cmd_") and v is not None
        )
        if (holder is not None and not self.lease.released.get(holder, True)) or moving:
            who = self._name(holder) if holder is not None else "the arm"
            return f"{who} is driving: let go of the deadman and let the arm stop"
        return None

    def run_excitation(
        self, track: InputTrack, preset_name: str, overrides: dict[str, Any]
    ) -> Player:
        self.set_modes(preset_name, overrides, "calibration")
        self.reset("calibration")  # from home, like every scripted run
        self.lease.holder = None
        self.player = Player(
            self.control,
            track,
            "calibration",
            preset_name,
            None,
            self.control.params.sim.control_dt,
        )
        self.player.start()
        return self.player

    def recordings_root(self) -> Path:
        return self.store.root

    def believed(self) -> tuple[Path, Path]:
        return self.control.params.sim.model_path, self.control.params.calibration

    def use_model(self, model: Path, calibration: Path) -> None:
        """The control process restarted on fitted files (the twin follows them)."""
        inner = self.control.inner
        sim = inner.params.sim.model_copy(update={"model_path": model})
        inner.params = inner.params.model_copy(update={"sim": sim, "calibration": calibration})
        inner.restart()
        old = self.fit_watch
        self.fit_watch = FitWatch(model, old.dt, self._fit_changed, old.lag)
        self.recorder.listeners[self.recorder.listeners.index(old.feed)] = self.fit_watch.feed
        inner.on_start[inner.on_start.index(old.reset)] = self.fit_watch.reset
        self.fit_text = None
        self.phantom.model_path = model
        worker, self.phantom.worker = self.phantom.worker, None
        if worker is not None:
            worker.close()
