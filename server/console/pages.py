"""The pages connected to the console, as a mixin of Console: who joins and leaves,
whose pad drives (SPEC §10: one operator holds the lease), a page's pad and commands
to the loop, an explicit take-over and a silent holder's lease expiring."""

from __future__ import annotations

import contextlib
import logging
from typing import Any

from fastapi import WebSocket

from server.console.clients import Client
from server.console.lease import Lease
from server.console.messages import CommandMsg, InputMsg, LeaseMsg, MarkMsg, NameMsg
from server.console.player import Player
from server.control.gamepad import map_input
from server.recording.store import RecordingBusyError
from server.signals import N_AXES, N_BUTTONS

log = logging.getLogger(__name__)

LEASE_IDLE_S = 1.0  # a driving page silent this long loses the lease


class Pages:
    # (the Console's own attributes and methods, which these use)
    clients: dict[int, Client]
    lease: Lease
    control: Any
    settings: Any
    config: Any
    plan: Any
    recorder: Any
    notices: Any
    player: Player | None
    _ids: Any
    event: Any
    estop: Any
    reset: Any
    mark: Any
    record_input: Any
    stop_replay: Any
    _name: Any

    def join(self, ws: WebSocket) -> Client:
        c = Client(ws, next(self._ids))
        self.clients[c.id] = c
        return c

    def leave(self, c: Client) -> None:
        self.clients.pop(c.id, None)
        if self.lease.release(c.id):
            self.control.release_input()
            log.info("page %d left: lease and input released", c.id)

    @property
    def driver(self) -> int | None:
        return self.lease.holder

    def offer_input(self, c: Client, live: bool, deadman: bool) -> str:
        """What to do with a page's input: 'drive', 'neutral' or 'ignore' (Lease.offer).
        Nobody drives while a recording is replayed."""
        if self.player is not None and self.player.active:
            return "ignore"
        return self.lease.offer(c.id, live, deadman)

    def page_input(self, c: Client, msg: InputMsg) -> None:
        """A page's pad: to the loop if this page drives (SPEC §10: one operator).  Its
        e-stop button stops the arms from any page, driving or not, in every state."""
        live = msg.source != "none"
        pad = map_input(self.config.input, msg.axes, msg.buttons)
        if pad.estop and not c.estop_held:
            self.estop(f"pad of page {c.id}")
        c.estop_held = pad.estop
        verdict = self.offer_input(c, live, pad.deadman)
        replaying = self.player is not None and self.player.active
        if verdict == "ignore" and self.lease.holder is None and not live and not replaying:
            # Nobody drives and this page has nothing held: the loop sees the deadman let
            # go, so the first press of a page that then takes the lease moves the arm.
            self.control.send_input(
                msg.seq, msg.t, [0.0] * N_AXES, [0.0] * N_BUTTONS, False, page=c.id
            )
        if verdict == "drive":
            if self.plan.state == "preview":  # the stick drives the phantom only
                self.plan.take(msg.axes, msg.buttons)
                self.control.send_input(
                    msg.seq,
                    msg.t,
                    [0.0] * N_AXES,
                    [0.0] * N_BUTTONS,
                    live,
                    shown=(msg.axes, msg.buttons),
                    page=c.id,
                )
            elif self.plan.state in ("sent", "running"):  # the plan drives: the stick waits
                self.control.send_input(
                    msg.seq, msg.t, [0.0] * N_AXES, [0.0] * N_BUTTONS, live, page=c.id
                )
            else:
                self.control.send_input(msg.seq, msg.t, msg.axes, msg.buttons, live, page=c.id)
            self.record_input(c, msg.seq, msg.t, msg.axes, msg.buttons, msg.source)
        elif verdict == "neutral":  # a new holder with the deadman held: not yet
            self.control.send_input(
                msg.seq, msg.t, [0.0] * N_AXES, [0.0] * N_BUTTONS, True, page=c.id
            )

    async def page_command(self, c: Client, msg: CommandMsg | NameMsg | MarkMsg) -> None:
        if isinstance(msg, NameMsg):
            c.name = msg.name.strip() or None
            self.recorder.event("name", client=c.id, name=c.name)
        elif isinstance(msg, MarkMsg):
            try:
                self.mark(msg.note, f"page {c.id}")
            except RecordingBusyError as exc:  # told in the event log: the page shows it
                self.notices.add("mark", str(exc), "warn")
        elif msg.type == "estop":  # any page may stop the arms
            self.estop(f"page {c.id}")
        elif msg.type == "take":
            await self.take_control(c)
        else:
            self.reset(f"page {c.id}", msg.posture or "home")

    async def take_control(self, c: Client) -> None:
        """An explicit take-over: the arm is stopped first; the holder is told."""
        if self.player is not None and self.player.active:
            await self.stop_replay(f"{self._name(c.id)} taking control")
        old = self.lease.take(c.id)
        self.control.release_input()
        frm = f" from {self._name(old)}" if old is not None else ""
        self.event("lease", f"{self._name(c.id)} took control{frm}", holder=c.id, taken_from=old)
        if old is not None and old in self.clients:
            msg = LeaseMsg(by=c.id, at=self.lease.since, by_name=c.name)
            with contextlib.suppress(Exception):
                await self.clients[old].ws.send_text(msg.model_dump_json())
        log.info("page %d took control%s", c.id, f" from page {old}" if old else "")

    def _expire_lease(self) -> None:
        """A holder silent for LEASE_IDLE_S loses the lease.  (Its arm stopped long before,
        at the staleness limit: this only keeps a watcher's idle pad from taking
        control during a hiccup of the driver's frames.)"""
        idle_s = max(self.settings.staleness_ms / 1e3, LEASE_IDLE_S)
        old = self.lease.expire(idle_s)
        if old is not None:
            self.event(
                "lease",
                f"{self._name(old)} sent no input for {idle_s:.1f} s: the lease is free",
                "warn",
                holder=None,
                expired=old,
            )
            log.info("page %d sent no input for %.1f s: lease freed", old, idle_s)
