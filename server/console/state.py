"""The console's shared state: settings, the control process, the current modes,
the connected pages and which of them drives.  Routers get it by dependency."""

from __future__ import annotations

import asyncio
import itertools
import json
import logging
import time
from typing import Any

from server.console.broadcast import Broadcasting
from server.console.calibration_host import CalibrationHosting
from server.console.clients import Client
from server.console.lease import Lease
from server.console.modes_source import ModesSource
from server.console.notices import Level, Notices, StateWatch
from server.console.pages import Pages
from server.console.player import Player
from server.console.replaying import Replaying
from server.console.settings import Settings
from server.console.supervisor import ControlSupervisor
from server.control.config import Posture
from server.control.controller import ControlConfig
from server.control.loop import LoopParams
from server.control.modes import preset, presets_for
from server.errors import ConfigError
from server.ground.link import Link, LinkConfig, LinkedControl
from server.ground.phantom import PhantomRunner
from server.ground.plan_desk import PlanDesk
from server.identify.desk import CalibrationDesk
from server.identify.watch import FitWatch
from server.jobs.comparisons import Comparisons
from server.jobs.videos import Videos
from server.overrides import apply_overrides
from server.plant.factory import command_lag
from server.plant.sim import SimConfig
from server.recording.store import RecordingBusyError, RecordingStore
from server.recording.writer import Recorder
from server.training.live import Training, TrainingParts, open_training

log = logging.getLogger(__name__)

PHANTOM_EVERY_S = 0.1  # the phantom into the recording, for its video


class Console(Broadcasting, CalibrationHosting, Replaying, Pages):
    def __init__(self, settings: Settings, training: TrainingParts | None = None) -> None:
        self.settings = settings
        self.links_u = settings.links_u  # the model's upper arm: 2 links, or 3 (SPEC §2.6)
        self.preset: str | None = settings.start_preset
        self.modes_source = ModesSource(self.preset)
        self.config = ControlConfig(links_u=self.links_u, **preset(self.preset, self.links_u))
        params = LoopParams(
            plant=settings.plant,
            sim=SimConfig(model_path=settings.model, plant_model=settings.plant_model),
            io=settings.io,
            calibration=settings.calibration,
            staleness_ms=settings.staleness_ms,
        )
        self.link = Link(settings.link)
        self.control = LinkedControl(
            ControlSupervisor(params, self.config),
            self.link,
            estop_delayed=settings.link_estop == "delayed",
        )
        # The predictive display (SPEC §12): its thread is started with the server.
        self.phantom = PhantomRunner(
            lambda: self.control.shown,
            lambda: self.control.delayed_up,
            lambda: self.config,
            settings.model,
            params.sim.control_dt,
            stale_s=settings.staleness_ms / 1e3,
            members=settings.band_members,
            wide_mm=settings.band_wide_mm,
        )
        self.control.on_input = self.phantom.phantom.note_input
        self.phantom.phantom.lateness = self.link.late.copy  # (atomic: another thread appends)
        self._phantom_t = 0.0
        self.phantom.on_phantom = self._record_phantom
        self.control.on_modes = self.phantom.phantom.note_modes
        self.plan = PlanDesk(self)  # preview, then commit (SPEC §12)
        self.calibration = CalibrationDesk(self, settings.calibration_s)  # SPEC §14
        self.clients: dict[int, Client] = {}
        self.lease = Lease()
        self._ids = itertools.count(1)
        self.started = time.time()
        self.scene = None
        self.foxglove = None  # the live Foxglove server, with --foxglove
        self.player: Player | None = None
        self._plant_fault = 0
        self.notices = Notices()
        self.watch = StateWatch(self.event)
        self.modes_sent = 0
        self._before = (self.config, self.preset, self.modes_source.copy())
        # Every control session is recorded: opened as the loop starts, closed as it stops.
        self.store = RecordingStore(settings.recordings)
        self.comparisons = Comparisons(self.store, settings.model)
        self.videos = Videos(self.store)
        lag = command_lag(settings.plant)  # (the recording's and the fit watch's)
        self.recorder = Recorder(
            self.store,
            self.control.ex,
            params.sim.control_dt,
            self.control.process_alive,
            keep_bytes=settings.keep_gb * 1e9,
            min_free_bytes=settings.min_free_gb * 1e9,
            command_lag_ticks=lag,
        )
        self.control.on_start.append(
            lambda: self.recorder.begin(
                self.preset, self.config.model_dump(mode="json"), self.control.ex.modes_version()
            )
        )
        self.control.on_stop.append(self.recorder.end)
        # The fit watched live (SPEC §14): every tick against the believed model.
        self.fit_text: str | None = None
        self.fit_watch = FitWatch(settings.model, params.sim.control_dt, self._fit_changed, lag)
        self.recorder.listeners.append(self.fit_watch.feed)
        self.control.on_start.append(self.fit_watch.reset)
        self.training = Training(self, *(training or open_training(settings)))
        try:
            for rec_id in self.store.recover():
                log.warning("recording %s was interrupted (crash); it is kept and listed", rec_id)
        except OSError as exc:
            log.error("cannot check the recordings folder %s: %s", self.store.root, exc)

    # -- the link (SPEC §12) ------------------------------------------------------------

    def set_link(self, cfg: LinkConfig, source: str) -> None:
        """A new link while nobody drives; an event in the log and the recording."""
        attempt = self.training.running()
        if source != "training" and attempt is not None:
            raise RuntimeError(
                f"the training attempt '{attempt.task.name}' runs through its "
                "task's link: it changes once the attempt ends"
            )
        holder = self.lease.holder
        snap = self.control.snapshot()
        moving = snap is not None and any(
            v for k, v in snap["state"].items() if k.startswith("dq_cmd_") and v
        )
        if (holder is not None and not self.lease.released.get(holder, True)) or moving:
            who = self._name(holder) if holder is not None else "the arm"
            raise RuntimeError(
                f"{who} is driving: the link changes only while nobody drives "
                "(let go of the deadman and let the arm stop)"
            )
        self.link.configure(cfg)
        self.phantom.new_link()  # (the phantom's figures are the link's)
        self.event(
            "link",
            f"link: up {cfg.up_s:g} s, down {cfg.down_s:g} s, jitter "
            f"{cfg.jitter_s:g} s, loss {cfg.loss:.0%} (by {self.who(source)})",
            source=source,
            **cfg.model_dump(),
        )

    # -- safety requests (recorded as events) -----------------------------------------

    def event(self, kind: str, text: str, level: Level = "info", **data: Any) -> None:
        """One event: into the recording (with its sentence) and the event log."""
        self.recorder.event(kind, text=text, **data)
        self.notices.add(kind, text, level)

    def _name(self, client: int | None) -> str:
        """A page by its operator's name where it gave one, else by its number."""
        c = self.clients.get(client) if client is not None else None
        return c.name if c is not None and c.name else f"page {client}"

    def who(self, source: str) -> str:
        """A source ('page 3', 'pad of page 3', 'api') with the operator's name."""
        head, sep, num = source.rpartition("page ")
        return f"{head}{self._name(int(num))}" if sep and num.isdigit() else source

    def mark(self, note: str, source: str) -> str:
        """A mark with its note in the live recording (SPEC §7); its id.  Raises
        RecordingBusyError while nothing is being recorded."""
        rec = self.recorder.status()["recording"]
        if rec is None:
            raise RecordingBusyError(
                "nothing is being recorded now (the control process is "
                "not running, or the recording failed): no mark"
            )
        self.event("mark", f"mark by {self.who(source)}: {note}", note=note, source=source)
        return rec

    def split(self, source: str, **meta: Any) -> tuple[str, str]:
        """The live recording ends here and the next begins (SPEC §7); (ended, new).
        `meta`: the new recording's Meta fields (a training attempt's task, operator).
        Raises RecordingBusyError while nothing is being recorded."""
        old = self.recorder.status()["recording"]
        new = None
        if old is not None:
            new = self.recorder.split(
                self.preset,
                self.config.model_dump(mode="json"),
                self.control.ex.modes_version(),
                f"split by {self.who(source)}",
                **meta,
            )
        if old is None or new is None:
            why = "nothing is being recorded now (the control process is not running)"
            raise RecordingBusyError(self.recorder.error or f"{why}: nothing to split")
        self.notices.add("split", f"recording {old} ended; {new} began ({self.who(source)})")
        return old, new

    def estop(self, source: str) -> None:
        """From any source, in every state (SPEC §10); a replay playing ends too."""
        due = self.control.estop()
        travels = (
            ""
            if due is None
            else (f" (training: it travels the uplink, lands in {due - self.link.clock():.1f} s)")
        )
        self.event(
            "estop",
            f"E-STOP from {self.who(source)}{travels}",
            "bad",
            source=source,
            delayed=due is not None,
        )
        if self.player is not None and self.player.active:
            self.player.halt("the e-stop")  # (its end is logged as it ends)

    def reset(self, source: str, posture: Posture = "home") -> None:
        self.control.reset(posture)
        self.lease.disarm()
        to = "home" if posture == "home" else "to the bent ready posture"
        self.event(
            "reset",
            f"reset by {self.who(source)}: the arms travel {to}",
            source=source,
            posture=posture,
        )

    def disturb(self, dx_b: float, source: str) -> None:
        """A kick of the (simulated) base: its velocity steps by dx_b m/s (SPEC §13)."""
        if self.settings.plant != "sim":
            raise ConfigError("only the sim plant's base can be kicked (a damp task needs it)")
        self.control.disturb(dx_b)
        self.event(
            "disturb",
            f"the base was kicked ({dx_b * 1e3:+.1f} mm/s) by {source}",
            dx_b=dx_b,
            source=source,
        )

    def record_input(self, c: Client, seq: int, t: float, axes, buttons, source: str) -> None:
        self.recorder.event(
            "input", client=c.id, seq=seq, t_browser_ms=t, axes=axes, buttons=buttons, source=source
        )

    def _record_phantom(self, latest: dict[str, Any]) -> None:
        """The phantom as the ground showed it, into the recording (10 Hz at most)."""
        now = time.monotonic()
        if now - self._phantom_t >= PHANTOM_EVERY_S:
            self._phantom_t = now
            self.recorder.event("phantom", **latest)

    def _fit_changed(self, raised: bool, text: str) -> None:
        self.fit_text = text if raised else None
        self.event("fit", text, "warn" if raised else "info", raised=raised)

    # -- modes ------------------------------------------------------------------------

    def modes(self) -> dict[str, Any]:
        return {
            "preset": self.preset,
            "based_on": self.modes_source.based_on,
            "modified": self.modes_source.modified,
            "config": self.config.model_dump(mode="json"),
            "presets": list(presets_for(self.links_u)),
            "links_u": self.links_u,
        }

    def set_modes(
        self, preset_name: str | None, overrides: dict[str, Any], source: str = ""
    ) -> dict[str, Any]:
        """A preset (its two arm modes; every other setting kept), then dotted
        overrides on top; validated as a whole.  Any override makes the modes custom."""
        base = self.config
        if preset_name:
            arms = {k: v.model_dump() for k, v in preset(preset_name, self.links_u).items()}
            base = apply_overrides(
                base, [f"{a}.{k}={json.dumps(v)}" for a, m in arms.items() for k, v in m.items()]
            )
        locked = self.training.locked()
        if locked and source != "training":
            raise ConfigError(locked)
        cfg = apply_overrides(base, [f"{k}={json.dumps(v)}" for k, v in overrides.items()])
        if cfg.links_u != self.links_u:
            raise ConfigError(f"links_u is the model's ({self.links_u}); it cannot be set")
        self._before = (self.config, self.preset, self.modes_source.copy())
        text = self.modes_source.take(preset_name, self.config, cfg)
        if source and source not in ("training", "replay"):
            text += f" (by {self.who(source)})"
        self.config = cfg
        # (every change undone: the preset's own modes again)
        self.preset = None if self.modes_source.modified else self.modes_source.based_on
        self.send_modes(text, source)
        return self.modes()

    def send_modes(self, text: str, source: str) -> None:
        """The console's modes to the loop, and the "modes" event that records them (a
        replay of the recording takes them from it)."""
        self.modes_sent = self.control.set_config(self.config)
        self.event(
            "modes",
            text,
            preset=self.preset,
            based_on=self.modes_source.based_on,
            modified=self.modes_source.modified,
            config=self.config.model_dump(mode="json"),
            version=self.modes_sent,
            source=source,
        )

    async def change_modes(
        self,
        preset_name: str | None,
        overrides: dict[str, Any],
        wait_s: float = 1.0,
        source: str = "",
    ) -> dict[str, Any]:
        """set_modes, then the running loop's verdict: a set it refuses is reported
        (ConfigError with its reason) and the console's modes go back to those in force."""
        out = self.set_modes(preset_name, overrides, source)
        version = self.modes_sent
        t_end = time.monotonic() + wait_s
        while self.control.running() and time.monotonic() < t_end:
            verdict = self.control.modes_verdict(version)
            if verdict is not None:
                applied, why = verdict
                if applied:
                    return out
                self.config, self.preset, self.modes_source = self._before
                self.event(
                    "modes_refused",
                    f"the control loop refused the modes: {why}",
                    "bad",
                    version=version,
                    reason=why,
                )
                raise ConfigError(f"the control loop refused these modes: {why}")
            await asyncio.sleep(0.005)
        return out
