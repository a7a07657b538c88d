"""A thread's steady beat for the console's publishers (the 3D view, Foxglove): one step
a period to absolute times, a failed step logged and the beat kept."""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

log = logging.getLogger(__name__)


def every(period: float, step: Callable[[], None], stop: threading.Event, what: str) -> None:
    """Run `step` every `period` s until `stop` is set (call it as a thread's target)."""
    next_t = time.monotonic()
    while not stop.is_set():
        next_t += period
        try:
            step()
        except Exception:  # a publisher must never take the console down
            log.exception("%s failed; continuing", what)
        stop.wait(max(0.0, next_t - time.monotonic()))
