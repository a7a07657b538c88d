"""Real-time scheduling for the threads that keep a 1 kHz beat (the control loop,
the I/O-box emulator): on a shared 2-core machine a browser or a busy server would
otherwise take their CPU for tens of milliseconds."""

from __future__ import annotations

import os


def realtime_priority(priority: int) -> str:
    """SCHED_FIFO at `priority` for the calling thread (root or CAP_SYS_NICE; bounded by
    the kernel's RT throttling); else a better nice value; else as is.  Says which."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        return f"SCHED_FIFO priority {priority}"
    except (PermissionError, OSError, AttributeError):
        pass
    try:
        os.nice(-10)
        return "nice -10"
    except (PermissionError, OSError):
        return "normal priority (no permission for real-time scheduling: expect more jitter)"
