"""The host's beat locked to the I/O box's (SPEC §3): the box runs its own 1 kHz clock,
so a host ticking on its own clock meets each status at a phase set by when the two
happened to start (and, on real hardware, by their drift). Near one edge of that phase
a command catches the box's next tick on some ticks and the one after on others, so the
command's lag, which identification holds constant, changes from tick to tick (a fit
through the emulator read K_b 309, 320 or 329 of a true 320 by that phase alone).
Locked, each tick starts BEAT_AFTER_NS after the newest status arrived, the kernel's
receive time of that datagram: the reading is fresh and the command has most of a
period to reach the box before its next tick, every tick."""

from __future__ import annotations

import socket
import struct
import sys
import time

# (this Python's socket module does not name it; Linux's value on x86-64 and arm64)
SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35 if sys.platform == "linux" else None)
_TIMESPEC = struct.Struct("@ll")
BEAT_AFTER_NS = 300_000  # room for a status that is late, and for the command to get there
GAIN = 0.05  # of the phase error taken out per tick: locked within ~100 ticks
MAX_STEP_NS = 20_000  # a period never changes by more (a stray packet moves nothing far)


def stamp_arrivals(sock: socket.socket) -> bool:
    """Ask the kernel to stamp each datagram's arrival; False where it cannot."""
    if SO_TIMESTAMPNS is None:
        return False
    try:
        sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
    except OSError:
        return False
    return True


def recv_stamped(sock: socket.socket, bufsize: int) -> tuple[bytes, tuple, int | None]:
    """One datagram, its sender and its arrival on the monotonic clock (ns), or None
    where the kernel gave no stamp.  Raises what recvfrom raises."""
    data, anc, _flags, addr = sock.recvmsg(bufsize, socket.CMSG_SPACE(_TIMESPEC.size))
    for level, kind, raw in anc:
        if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS and len(raw) >= _TIMESPEC.size:
            sec, nsec = _TIMESPEC.unpack_from(raw)
            # (the stamp is on the wall clock: moved onto the monotonic one the loop keeps)
            return data, addr, sec * 1_000_000_000 + nsec - time.time_ns() + time.monotonic_ns()
    return data, addr, None


def beat_error_ns(t_start_ns: int, arrival_ns: int | None) -> int:
    """How much later than BEAT_AFTER_NS after the newest status this tick started
    (negative: earlier); 0 without a stamp (the beat is held where it is)."""
    if arrival_ns is None:
        return 0
    return t_start_ns - arrival_ns - BEAT_AFTER_NS


def correction_ns(error_ns: int) -> int:
    """The next period's change that takes a share of the phase error out."""
    return int(max(-MAX_STEP_NS, min(MAX_STEP_NS, -GAIN * error_ns)))
