"""Control authority (SPEC §10): one page holds the lease at a time; others watch.

A free lease goes to the first page that sends live input (a pad or keys).  Taking
it from a holder is an explicit request, and the holder is told.  A holder whose
input stops for a second loses it (its arm stopped at the staleness limit already,
so a hiccup of its frames does not hand control to a watcher's idle pad).  A new
holder moves nothing until
it has been seen once with the deadman let go, so a held stick never lurches the
arm at a hand-over.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

LAPSE_GRACE_S = 2.0


@dataclass
class Lease:
    holder: int | None = None
    since: float = 0.0  # wall time the holder got it
    last_input: float = 0.0  # monotonic time of the holder's last input
    armed: bool = False  # the holder was seen with the deadman let go
    previous: int | None = None  # who held it before the last take-over
    lapsed: tuple[int, float] | None = None  # (holder, when) of the last lease that lapsed
    # per page: was its last input seen with the deadman let go (a page without a pad
    # counts): a page that takes the lease so is armed at once
    released: dict[int, bool] = field(default_factory=dict)

    def offer(self, client: int, live: bool, deadman: bool) -> str:
        """Input from a page: 'drive' (apply it), 'neutral' (the holder, not yet armed:
        apply a released pad) or 'ignore' (not the holder: nothing moves)."""
        now = time.monotonic()
        was_released = self.released.get(client, False)
        self.released[client] = not deadman
        if self.holder is None and live:
            self._grant(client, now)
            self.armed = was_released  # seen let go just before: armed from the start
        if self.holder != client:
            return "ignore"
        self.last_input = now
        if not self.armed:
            if deadman:
                return "neutral"
            self.armed = True
        return "drive"

    def take(self, client: int) -> int | None:
        """An explicit take-over; returns the page it was taken from (or None).  A
        holder whose lease lapsed a moment ago (a hiccup of its frames) counts as the
        holder: it is told too."""
        old = self.holder if self.holder != client else None
        if old is None and self.lapsed is not None:
            who, when = self.lapsed
            if who != client and time.monotonic() - when < LAPSE_GRACE_S:
                old = who
        self.lapsed = None
        self._grant(client, time.monotonic())
        self.armed = self.released.get(client, False)
        self.previous = old
        return old

    def disarm(self) -> None:
        """After a reset the holder must let go of the deadman once more."""
        self.armed = False
        self.released = {k: False for k in self.released}

    def release(self, client: int) -> bool:
        self.released.pop(client, None)
        if self.holder != client:
            return False
        self.holder = None
        return True

    def expire(self, timeout_s: float) -> int | None:
        """Free the lease of a holder silent for timeout_s; returns that holder."""
        now = time.monotonic()
        if self.holder is not None and now - self.last_input > timeout_s:
            old, self.holder = self.holder, None
            self.lapsed = (old, now)
            return old
        return None

    def status(self) -> dict[str, Any]:
        return {
            "holder": self.holder,
            "since": self.since if self.holder else None,
            "previous": self.previous,
            "armed": self.armed and self.holder is not None,
        }

    def _grant(self, client: int, now: float) -> None:
        self.holder, self.since, self.last_input, self.armed = client, time.time(), now, False
