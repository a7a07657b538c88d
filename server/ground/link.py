"""The space link between the console (the ground) and the control process (onboard),
emulated (SPEC §12): a round trip of seconds, jitter that keeps the order, and loss.

Everything the console sends the loop crosses the uplink (operator input, modes,
resets, kicks) and everything it shows crosses the downlink (the loop's snapshots:
telemetry, the 3D view, /api/state).  The loop itself is unchanged: it acts on what
has arrived, stamped with its arrival onboard, so its staleness stop counts arrival
gaps (a steady link drives; an outage stops the arm).  The recording is written
onboard, so a delayed session replays bit-exact.  The e-stop never waits for an
emulated link: the testbed is in the room.

Loss drops input and telemetry frames; commands (modes, resets, kicks) are delivered,
as a command uplink retransmits until it is acknowledged.
"""

from __future__ import annotations

import asyncio
import logging
import random
import time
from collections import deque
from collections.abc import Callable
from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Field

from server.control.config import Posture
from server.signals import N_AXES, N_BUTTONS

log = logging.getLogger(__name__)

DOWN_KEPT = 20_000  # snapshots in flight: 30 s at a few hundred a second
Seconds = Annotated[float, Field(ge=0.0, le=30.0, allow_inf_nan=False)]


class LinkConfig(BaseModel):
    """One way's delays, the jitter and the loss (SPEC §12): `GET/PUT /api/link`."""

    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)

    up_s: Seconds = 0.0  # ground → onboard, s
    down_s: Seconds = 0.0  # onboard → ground, s
    jitter_s: Annotated[float, Field(ge=0.0, le=5.0, allow_inf_nan=False)] = 0.0
    loss: Annotated[float, Field(ge=0.0, le=1.0, allow_inf_nan=False)] = 0.0  # share dropped

    @property
    def direct(self) -> bool:
        """No emulated link at all: everything passes at once."""
        return self.up_s == self.down_s == self.jitter_s == self.loss == 0.0


LATE_KEPT = 300  # uplink deliveries whose lateness is kept (5 s of a 60 Hz pad)
LANDED_KEPT = 64  # inputs whose page is kept: the loop takes one within a tick of landing


class Link:
    """The uplink's queue (pumped by `run`, on the console's event loop) and the
    downlink's history of snapshots."""

    def __init__(
        self,
        cfg: LinkConfig | None = None,
        seed: int = 0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.cfg = cfg or LinkConfig()
        self.clock = clock
        self._rng = random.Random(seed)
        self._up: deque[tuple[float, Callable[[], None]]] = deque()
        self._last_due = 0.0
        self._down: deque[tuple[float, Any]] = deque()  # (arrival on the ground, snapshot)
        self._last_arrival = 0.0
        self._wake = asyncio.Event()
        self.dropped_up = self.dropped_down = 0
        # how late the pump delivered each of the last uplink items, s (the phantom takes
        # an input at the tick after it lands: its lateness is what the ground must guess)
        self.late: deque[float] = deque(maxlen=LATE_KEPT)

    def configure(self, cfg: LinkConfig) -> None:
        self.cfg = cfg
        self._wake.set()

    def _jitter(self) -> float:
        """One packet's extra delay, either way (drawn only when there is jitter)."""
        return self._rng.uniform(0.0, self.cfg.jitter_s) if self.cfg.jitter_s else 0.0

    # -- uplink -----------------------------------------------------------------------

    def up(self, send: Callable[[], None], droppable: bool = True) -> float | None:
        """`send` called once it has crossed the uplink: its due time (None: lost)."""
        cfg = self.cfg
        if cfg.direct and not self._up:
            send()
            return self.clock()
        if droppable and cfg.loss > 0.0 and self._rng.random() < cfg.loss:
            self.dropped_up += 1
            return None
        due = max(self.clock() + cfg.up_s + self._jitter(), self._last_due)  # (order kept)
        self._last_due = due
        self._up.append((due, send))
        self._wake.set()
        return due

    def pending(self) -> int:
        return len(self._up)

    def deliver(self, now: float | None = None) -> float | None:
        """Everything due by `now`, sent in order; the next due time (None: empty)."""
        now = self.clock() if now is None else now
        while self._up and self._up[0][0] <= now:
            due, send = self._up.popleft()
            self.late.append(now - due)
            try:
                send()
            except Exception:  # one bad delivery must not end the link
                log.exception("link: an uplink delivery failed; continuing")
        return self._up[0][0] if self._up else None

    async def run(self) -> None:
        """The uplink's pump: sleeps to the next due time, or until something is sent."""
        while True:
            nxt = self.deliver()
            self._wake.clear()
            if nxt is None:
                await self._wake.wait()
                continue
            try:
                await asyncio.wait_for(self._wake.wait(), max(0.0, nxt - self.clock()))
            except TimeoutError:
                pass

    # -- downlink ---------------------------------------------------------------------

    def down(self, item: Any, now: float | None = None) -> None:
        """A snapshot leaves onboard at `now`: it reaches the ground down_s (and some
        jitter, order kept) later, unless the loss drops it."""
        cfg = self.cfg
        now = self.clock() if now is None else now
        if cfg.loss > 0.0 and self._rng.random() < cfg.loss:
            self.dropped_down += 1
            return
        arrive = max(now + cfg.down_s + self._jitter(), self._last_arrival)
        self._last_arrival = arrive
        self._down.append((arrive, item))
        while len(self._down) > DOWN_KEPT:
            self._down.popleft()

    def drained(self, now: float | None = None) -> bool:
        """Nothing left in flight on the downlink (what was there is let go)."""
        now = self.clock() if now is None else now
        if self._down and self._last_arrival > now:
            return False
        self._down.clear()
        return True

    def received(self, now: float | None = None) -> Any:
        """The newest snapshot that has reached the ground by `now` (None: none yet)."""
        now = self.clock() if now is None else now
        q = self._down
        while len(q) > 1 and q[1][0] <= now:
            q.popleft()  # the front is the newest arrived
        return q[0][1] if q and q[0][0] <= now else None


class LinkedControl:
    """The control process as the ground reaches it: the Supervisor's interface, with
    what goes up and what comes down crossing the link.  Everything else (the
    process's life, its pid, the e-stop) is the Supervisor's own."""

    def __init__(self, control: Any, link: Link, estop_delayed: bool = False) -> None:
        self.inner = control
        self.link = link
        self.estop_delayed = estop_delayed  # training: the stop travels (--link-estop)
        self._estop_due: float | None = None
        self._flight: list[tuple[str, float, float]] = []  # (what, lands, confirmed)
        self._version = 0  # the last mode version sent up
        self._shown: dict[str, Any] | None = None  # the state the ground shows
        # (seq, page) of the inputs landed last: the loop's input_seq says whose it took
        self._landed: deque[tuple[int, int | None]] = deque(maxlen=LANDED_KEPT)
        self.on_input: Callable[[float | None, list, list, bool], None] | None = None
        self.on_modes: Callable[[float | None, int, dict[str, Any]], None] | None = None

    def __getattr__(self, name: str) -> Any:  # start, stop, restart, running, pid, …
        return getattr(self.inner, name)

    def send_input(
        self,
        seq: int,
        t_browser: float,
        axes,
        buttons,
        connected: bool,
        shown: tuple[list, list] | None = None,
        page: int | None = None,
    ) -> None:
        """`shown`: what the phantom is to take instead (a plan's preview: the stick
        drives the phantom only, while the loop is sent it let go); `page`: whose it is."""
        # (stamped with its arrival onboard when it lands: the loop's staleness counts that)
        axes, buttons = list(axes), list(buttons)

        def land() -> None:
            self.inner.send_input(seq, t_browser, axes, buttons, connected)
            self._landed.append((seq, page))

        lands = self.link.up(land)
        if self.on_input is not None:  # (the phantom: what lands onboard, and when)
            self.on_input(lands, *(shown or (axes, buttons)), connected)

    def release_input(self) -> None:
        lands = self.link.up(self.inner.release_input, droppable=False)
        if self.on_input is not None:
            self.on_input(lands, [0.0] * N_AXES, [0.0] * N_BUTTONS, False)  # (as sent)

    def set_config(self, config: Any) -> int:
        """The mode version it will have onboard (the loop's verdict comes back later)."""
        self._version = max(self._version, self.inner.ex.modes_version()) + 1
        self.inner.config = config  # (a restart starts the loop on the modes in force)
        lands = self.link.up(lambda: self.inner.set_config(config), droppable=False)
        if self.on_modes is not None:  # (the phantom: the twin takes them when they land)
            self.on_modes(lands, self._version, config.model_dump(mode="json"))
        return self._version

    def estop(self) -> float | None:
        """At once (the testbed is in the room), unless training with a travelling
        stop: then it crosses the uplink like a command; the time it lands."""
        if not self.estop_delayed or self.link.cfg.direct:
            self.inner.estop()
            self._flew("estop", self.link.clock())
            return None
        due = self.link.up(self.inner.estop, droppable=False)
        if self._estop_due is None or (due is not None and due < self._estop_due):
            self._estop_due = due
        self._flew("estop", due)
        return due

    def _flew(self, what: str, lands: float | None) -> None:
        """A stop or reset sent: the ground sees it done once the state of its landing
        has come down (at the longest jitter).  Nothing to tell on a direct link."""
        cfg = self.link.cfg
        if cfg.direct or lands is None:
            return
        self._flight.append((what, lands, lands + cfg.down_s + cfg.jitter_s))

    def in_flight(self) -> list[dict[str, Any]]:
        """The stops and resets sent and not yet confirmed, the oldest first."""
        now = self.link.clock()
        self._flight = [f for f in self._flight if f[2] > now]
        return [
            {"what": w, "lands_in_s": max(0.0, lands - now), "confirmed_in_s": done - now}
            for w, lands, done in self._flight
        ]

    @property
    def estop_lands_in(self) -> float | None:
        """Seconds until a travelling stop lands onboard (None: none on its way)."""
        if self._estop_due is None:
            return None
        left = self._estop_due - self.link.clock()
        if left <= 0.0:
            self._estop_due = None
            return None
        return left

    def send_plan(self, block: Any) -> float | None:
        """A committed plan goes up like a command; the time it lands."""
        return self.link.up(lambda: self.inner.send_plan(block), droppable=False)

    def reset(self, posture: Posture = "home") -> None:
        self._flew("reset", self.link.up(lambda: self.inner.reset(posture), droppable=False))

    def disturb(self, dx_b: float) -> None:
        self.link.up(lambda: self.inner.disturb(dx_b), droppable=False)

    def _input_from(self, seq: float | None) -> int | None:
        """The page of the landed input the loop has taken (by its input_seq, which may
        lag the landing by a tick); None for a replay's, a release's or none."""
        for landed, page in reversed(tuple(self._landed)):  # (a copy: the pump appends)
            if landed == seq:
                return page
        return None

    @property
    def shown(self) -> dict[str, Any] | None:
        """The state the ground shows now (as the last snapshot() left it)."""
        return self._shown

    @property
    def delayed_up(self) -> float | None:
        """The uplink's delay when the link delays anything (None: it is direct)."""
        return None if self.link.cfg.direct else self.link.cfg.up_s

    def snapshot(self) -> dict[str, Any] | None:
        """The newest state that has reached the ground; until a newer one arrives, the
        one shown before (a link just lengthened leaves no gap), and None once the loop
        is down and nothing of it is left in flight.  Each carries `input_from`: the
        page whose input the loop had taken last when it was made (through a link the
        state shown predates what a page sent for a round trip: #35 item 7)."""
        snap = self.inner.snapshot()
        if snap is not None:
            snap = {**snap, "input_from": self._input_from(snap["status"].get("input_seq"))}
        link = self.link
        if link.cfg.direct and link.drained():
            self._shown = snap
            return snap
        if snap is not None:
            link.down(snap)
        got = link.received()
        if got is not None:
            self._shown = got
        elif snap is None and link.drained():
            self._shown = None
        return self._shown
