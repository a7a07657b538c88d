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


def lock_memory() -> str:
    """mlockall(current and future): every page this process has mapped is faulted in
    now and never paged out, so no page fault (a disk read of a library page, say)
    lands inside a tick.  Best effort; says what it did."""
    import ctypes
    import ctypes.util

    MCL_CURRENT, MCL_FUTURE = 1, 2
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        if libc.mlockall(MCL_CURRENT | MCL_FUTURE) == 0:
            return "memory locked"
        return f"memory not locked ({os.strerror(ctypes.get_errno())})"
    except (OSError, AttributeError) as exc:
        return f"memory not locked ({exc})"
