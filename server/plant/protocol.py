"""The TREP I/O-box protocol over UDP, version 1 (docs/hardware-protocol.md).

Three packet kinds, little-endian, fixed size, each starting with a 4-byte magic
and a version byte.  One definition serves both ends (the hardware backend and
the emulator), so the layouts cannot drift apart.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

VERSION = 1
SUPPORTED = (1,)  # versions this build speaks

MAGIC_HELLO = b"TRPH"
MAGIC_COMMAND = b"TRPC"
MAGIC_STATUS = b"TRPS"

# HELLO (host → box, and the box's answer): magic, version wanted (host) / chosen
# (box; 0 = none in common), lowest and highest version the sender speaks, box
# watchdog in ms (box → host; 0 from the host), reserved.
HELLO = struct.Struct("<4sBBBxHH")  # 12 bytes
# COMMAND (host → box, every control tick): magic, version, flags, reserved,
# sequence, host time (µs), DAC codes of the 4 motor drivers (u1 u2 l1 l2).
COMMAND = struct.Struct("<4sBBHIQ4h")  # 28 bytes
# STATUS (box → host, every box tick): magic, version, flags, reserved, box
# sequence, last command sequence applied, box time (µs), encoder counters
# (u1 u2 l1 l2), strain-gauge ADC code, reserved.
STATUS = struct.Struct("<4sBBHIIQ4ihh")  # 44 bytes

# COMMAND flags
CMD_ENABLE = 0x01  # drivers enabled; 0 = DAC outputs forced to zero
CMD_CLEAR_FAULT = 0x02  # re-arm the box after its watchdog tripped
# STATUS flags
ST_ENABLED = 0x01  # the enable line is high: the DACs follow the commands
ST_WATCHDOG = 0x02  # no valid command within the watchdog time: DACs zeroed, latched
ST_FAULT = 0x04  # any other box fault (e.g. a driver fault input): DACs zeroed

DAC_MAX = 32767
ADC_MAX = 2047  # 12-bit signed: -2048 … 2047


class ProtocolError(ValueError):
    """A datagram that is not a valid packet of a version we speak (counted, ignored)."""


@dataclass(frozen=True, slots=True)
class Hello:
    version: int
    lowest: int
    highest: int
    watchdog_ms: int = 0

    def pack(self) -> bytes:
        return HELLO.pack(MAGIC_HELLO, self.version, self.lowest, self.highest, self.watchdog_ms, 0)


@dataclass(frozen=True, slots=True)
class Command:
    seq: int
    t_us: int
    dac: tuple[int, int, int, int]
    flags: int = CMD_ENABLE

    def pack(self) -> bytes:
        return COMMAND.pack(
            MAGIC_COMMAND, VERSION, self.flags, 0, self.seq & 0xFFFFFFFF, self.t_us, *self.dac
        )


@dataclass(frozen=True, slots=True)
class Status:
    seq: int
    cmd_seq: int
    t_us: int
    enc: tuple[int, int, int, int]
    adc: int
    flags: int = ST_ENABLED

    def pack(self) -> bytes:
        return STATUS.pack(
            MAGIC_STATUS,
            VERSION,
            self.flags,
            0,
            self.seq & 0xFFFFFFFF,
            self.cmd_seq & 0xFFFFFFFF,
            self.t_us,
            *self.enc,
            self.adc,
            0,
        )


def choose_version(lowest: int, highest: int) -> int:
    """The highest version both sides speak, or 0."""
    common = [v for v in SUPPORTED if lowest <= v <= highest]
    return max(common) if common else 0


def decode(data: bytes) -> Hello | Command | Status:
    """One datagram → a packet; anything else raises ProtocolError (to be counted)."""
    magic = data[:4]
    try:
        if magic == MAGIC_STATUS and len(data) == STATUS.size:
            _m, ver, flags, _r, seq, cseq, t_us, e1, e2, e3, e4, adc, _r2 = STATUS.unpack(data)
            _check_version(ver)
            return Status(seq, cseq, t_us, (e1, e2, e3, e4), adc, flags)
        if magic == MAGIC_COMMAND and len(data) == COMMAND.size:
            _m, ver, flags, _r, seq, t_us, d1, d2, d3, d4 = COMMAND.unpack(data)
            _check_version(ver)
            return Command(seq, t_us, (d1, d2, d3, d4), flags)
        if magic == MAGIC_HELLO and len(data) == HELLO.size:
            _m, ver, lo, hi, wd, _r = HELLO.unpack(data)
            return Hello(ver, lo, hi, wd)
    except struct.error as exc:  # pragma: no cover - sizes are checked above
        raise ProtocolError(str(exc)) from None
    raise ProtocolError(f"not a TREP I/O packet ({len(data)} bytes, magic {magic!r})")


def _check_version(ver: int) -> None:
    if ver not in SUPPORTED:
        raise ProtocolError(f"protocol version {ver} not spoken here (speaks {SUPPORTED})")


def seq_newer(a: int, b: int) -> bool:
    """a is after b in 32-bit wrap-around sequence arithmetic."""
    return 0 < ((a - b) & 0xFFFFFFFF) < 0x80000000
