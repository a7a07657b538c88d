"""A recording replayed in the console (SPEC §7), as a mixin of Console: its start
(the recording's model checked, the arms reset home), the recording's own events at
their times, and its end, however it came, logged, with the live modes put back."""

from __future__ import annotations

import logging
from typing import Any

from server.console.player import Player
from server.control.config import Posture
from server.control.controller import ControlConfig
from server.control.modes import preset
from server.inputfile import SessionEvent
from server.recording.track import track_from_recording

log = logging.getLogger(__name__)


class Replaying:
    # (the Console's own attributes and methods, which these use)
    control: Any
    store: Any
    lease: Any
    links_u: int
    player: Player | None
    config: ControlConfig
    preset: str | None
    modes_source: Any
    modes_sent: int
    event: Any
    reset: Any
    set_modes: Any
    send_modes: Any
    disturb: Any

    async def start_replay(
        self,
        rec_id: str,
        preset_name: str,
        events: bool = True,
        overrides: dict[str, Any] | None = None,
    ) -> dict[str, Any]:
        """`overrides`: settings on top of the preset (a training task's, to watch it)."""
        preset(preset_name, self.links_u)  # unknown, or another model's: refused (ConfigError)
        # (RecordingError / InputFileError: not one of ours, empty, or the other model's)
        track = track_from_recording(self.store, rec_id, self.links_u)
        await self.stop_replay("another replay")
        live = (self.config, self.preset, self.modes_source.copy())
        self.set_modes(preset_name, overrides or {}, "replay")
        self.reset("replay")  # the recording started at home: so does its replay
        self.lease.holder = None
        self.player = Player(
            self.control,
            track,
            rec_id,
            preset_name,
            self._replayed_event if events else None,
            self.control.params.sim.control_dt,
            lambda p: self._replay_ended(p, live),
        )
        self.event(
            "replay",
            f"replay of {rec_id} through {preset_name}",
            recording=rec_id,
            preset=preset_name,
            action="start",
        )
        self.player.start()
        return self.player.status()

    def _replayed_event(self, ev: SessionEvent) -> None:
        """A recording's own e-stop, reset or mode set, replayed at its time (SPEC §7)."""
        if ev.estop:
            self.control.estop()
            self.event("estop", "E-STOP (replayed from the recording)", "bad", source="replay")
        if ev.reset:
            posture: Posture = "ready" if ev.ready else "home"
            self.control.reset(posture)
            self.event(
                "reset",
                f"reset (replayed from the recording: {posture})",
                source="replay",
                posture=posture,
            )
        if ev.disturb:
            self.disturb(ev.disturb, "replay")
        if ev.config is not None:
            try:
                cfg = ControlConfig.model_validate(ev.config)
            except ValueError as exc:
                log.error("replay: the recording's mode set is not valid here: %s", exc)
                return
            if cfg.links_u != self.links_u:  # a recording of the other model
                log.error(
                    "replay: the recording's mode set is for a %d-link upper arm; this "
                    "model's has %d: not applied",
                    cfg.links_u,
                    self.links_u,
                )
                return
            self.config, self.preset = cfg, None
            self.modes_source.replaced()
            self.send_modes("modes changed (replayed from the recording)", "replay")

    def _replay_ended(self, player: Player, live: tuple[ControlConfig, str | None, Any]) -> None:
        """A replay's end, however it came (its last frame, a stop, an e-stop): logged,
        and the live session's modes back in force, as they were before it (a "modes"
        event too: a replay of this session's recording ends on them as well)."""
        at = f"{player.position:.1f} of {player.duration:.1f} s"
        why = "it ran to its end" if player.state == "done" else f"stopped by {player.why}"
        self.event(
            "replay",
            f"the replay of {player.recording} ended: {why} ({at})",
            recording=player.recording,
            action="stop",
            state=player.state,
            reason=player.why,
            position_s=round(player.position, 3),
        )
        self.config, self.preset, self.modes_source = live
        name = self.modes_source.name
        self.send_modes(f"modes: {name} (the live session's, back after the replay)", "replay")

    async def stop_replay(self, why: str = "the console") -> None:
        # (a halted one too, until it has ended: its end puts the live modes back)
        if self.player is not None and not self.player.ended:
            await self.player.stop(why=why)  # (its end is logged as it ends)

    def replay_status(self) -> dict[str, Any] | None:
        return self.player.status() if self.player is not None else None
