"""The calibration run in the console (SPEC §14): the scripted excitation through the
live loop (every guard acts, the e-stop ends it), recorded as its own recording with a
`calibration` event, then identification on it in a low-priority process, and "use":
the control process restarted on the fitted files."""

from __future__ import annotations

import asyncio
import json
import logging
import os
import sys
from pathlib import Path
from typing import Any, Literal, Protocol

from server.errors import ConfigError
from server.identify.excitation import DEFAULT_S, PRESETS, SETTINGS, excitation
from server.inputfile import InputTrack

log = logging.getLogger(__name__)

CalState = Literal["idle", "running", "fitting", "done", "failed"]
RUN_SHARE = 0.7  # of the progress bar: the run; the rest the fit
POLL_S = 0.1
MODELS = "models"  # the fitted files, under the recordings folder


class CalibrationHost(Protocol):
    """What the desk uses of the console: why it is busy now, the excitation fed to the
    loop (a player with `state`, `position`, `duration`), the recording's split, the
    recordings folder, the event log, and a restart on other files."""

    links_u: int  # the model's upper arm (the excitation's preset is the arm's)

    def calibration_busy(self) -> str | None: ...

    def run_excitation(self, track: InputTrack, preset: str, overrides: dict[str, Any]) -> Any: ...

    def split(self, source: str, **meta: Any) -> tuple[str, str]: ...

    def recordings_root(self) -> Path: ...

    def believed(self) -> tuple[Path, Path]: ...

    def use_model(self, model: Path, calibration: Path) -> None: ...

    def event(self, kind: str, text: str, level: Any = "info", **data: Any) -> None: ...


def _overrides() -> dict[str, Any]:
    out: dict[str, Any] = {}
    for s in SETTINGS:
        k, _, v = s.partition("=")
        out[k] = json.loads(v) if v[:1].isdigit() else v
    return out


class CalibrationDesk:
    def __init__(self, host: CalibrationHost, duration_s: float = DEFAULT_S) -> None:
        self.host = host
        self.duration_s = duration_s
        self.state: CalState = "idle"
        self.progress = 0.0
        self.reason = ""
        self.recording: str | None = None
        self.result: dict[str, Any] | None = None
        self.folder: Path | None = None
        self._task: asyncio.Task[None] | None = None
        self._player: Any = None
        self._proc: asyncio.subprocess.Process | None = None

    def status(self) -> dict[str, Any]:
        return {
            "state": self.state,
            "progress": round(self.progress, 3),
            "reason": self.reason,
            "recording": self.recording,
            "result": self.result,
            "folder": str(self.folder) if self.folder else None,
            "duration_s": self.duration_s,
        }

    # -- actions ------------------------------------------------------------------------

    def start(self) -> None:
        if self.state in ("running", "fitting"):
            raise ConfigError(f"a calibration is already {self.state}")
        busy = self.host.calibration_busy()
        if busy:
            raise ConfigError(f"no calibration now: {busy}")
        _old, rec = self.host.split("calibration")
        self.recording, self.result, self.reason = rec, None, ""
        self.state, self.progress = "running", 0.0
        self.host.event(
            "calibration",
            f"calibration run: {self.duration_s:.0f} s of excitation "
            "through the loop, then identification",
            action="start",
            recording=rec,
        )
        track, preset = excitation(self.duration_s), PRESETS[self.host.links_u]
        self._player = self.host.run_excitation(track, preset, _overrides())
        self._task = asyncio.create_task(self._run(), name="calibration")

    async def abort(self, why: str = "aborted") -> None:
        if self.state not in ("running", "fitting"):
            raise ConfigError(f"no calibration runs (it is {self.state})")
        if self._player is not None and self._player.active:
            await self._player.stop()
        if self._proc is not None and self._proc.returncode is None:
            self._proc.kill()
        self._fail(f"{why}; its recording {self.recording} is kept")

    def use(self) -> dict[str, Any]:
        if self.state != "done" or self.folder is None:
            raise ConfigError("nothing to use: run a calibration to its end first")
        busy = self.host.calibration_busy()
        if busy:
            raise ConfigError(
                f"not while {busy.split(': ')[0]}: the control process restarts "
                "on the fitted files only at rest"
            )
        model, cal = self.folder / "model.xml", self.folder / "calibration.toml"
        self.host.use_model(model, cal)
        self.host.event(
            "calibration",
            f"the fitted model of {self.recording} is in use: the control process restarted on it",
            action="use",
            model=str(model),
            calibration=str(cal),
        )
        return self.status()

    # -- the run --------------------------------------------------------------------------

    def _fail(self, why: str) -> None:
        self.state, self.reason = "failed", why
        self.host.event(
            "calibration", f"calibration failed: {why}", "bad", action="fail", reason=why
        )

    async def _run(self) -> None:
        p = self._player
        try:
            while p.active:
                self.progress = RUN_SHARE * min(p.position / max(p.duration, 1e-9), 1.0)
                await asyncio.sleep(POLL_S)
            if p.state != "done":
                if self.state == "running":  # (not aborted: an e-stop, a fault)
                    why = "e-stop" if p.state == "stopped" else p.state
                    self._fail(
                        f"the run ended early ({why}); its recording {self.recording} is kept"
                    )
                return
            self.host.split("calibration")  # the run's recording ends with the run
            self.host.event(
                "calibration",
                f"calibration run recorded as {self.recording}",
                action="recorded",
                recording=self.recording,
            )
            await self._fit()
        except asyncio.CancelledError:
            raise
        except Exception as exc:
            log.exception("calibration failed")
            self._fail(str(exc))

    async def _fit(self) -> None:
        assert self.recording is not None
        self.state, self.progress = "fitting", RUN_SHARE
        root = self.host.recordings_root()
        out = root / MODELS / self.recording
        out.parent.mkdir(parents=True, exist_ok=True)
        model, cal = self.host.believed()
        # A process of its own at low priority: the fit's minutes of rollouts must not
        # slow the control loop or the server.
        self._proc = await asyncio.create_subprocess_exec(
            sys.executable,
            "-m",
            "server.cli",
            "identify",
            str(root / self.recording),
            "--out",
            str(out),
            "--model",
            str(model),
            "--calibration",
            str(cal),
            stdout=asyncio.subprocess.PIPE,
            stderr=asyncio.subprocess.PIPE,
            preexec_fn=lambda: os.nice(10),
        )
        assert self._proc.stderr is not None and self._proc.stdout is not None
        errors: list[str] = []
        async for raw in self._proc.stderr:
            line = raw.decode(errors="replace").strip()
            if line.startswith("identify: iteration"):
                n = int(line.split()[2].rstrip(","))
                self.progress = RUN_SHARE + (1 - RUN_SHARE) * min(n / 10.0, 0.95)
            elif line:
                errors.append(line)
        out_text = (await self._proc.stdout.read()).decode()
        if await self._proc.wait() != 0 or self.state != "fitting":
            if self.state == "fitting":
                self._fail(next((e for e in errors if "error" in e), "identification failed"))
            return
        self.result = json.loads(out_text)
        self.folder = out
        self.state, self.progress = "done", 1.0
        self.host.event(
            "calibration",
            f"calibration identified ({len(self.result)} figures): {out}",
            action="done",
            folder=str(out),
        )
