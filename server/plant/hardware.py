"""The hardware backend: the testbed's real-time I/O box over UDP (SPEC §3).

Per control tick the backend drains its socket without blocking, takes the status of
the box tick it is locked to (encoder counters, strain-gauge code; the newest one
unless the host has fallen behind), and sends one command (D/A codes).
Isolated losses are ridden through by holding the last reading.  No status for
`link.fault_after_ms`, or the box reporting its watchdog or a fault, is a *fault*:
the loop stops the arms and only an operator reset (deactivate → activate) clears
it, and only once the box answers again.  Every late, lost, duplicated,
out-of-order and malformed packet is counted (see `diagnostics`).
"""

from __future__ import annotations

import ipaddress
import logging
import math
import socket
import time
from collections.abc import Sequence
from pathlib import Path
from types import ModuleType
from typing import Annotated, Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from server.errors import PlantError
from server.jit.codec import size
from server.plant.base import (
    FAULT_BOX,
    FAULT_NONFINITE,
    FAULT_SILENT,
    FAULT_WATCHDOG,
    KernelReading,
    Plant,
    PlantKernel,
    Reading,
    fault_text,
)
from server.plant.beat import beat_error_ns, recv_stamped, stamp_arrivals
from server.plant.calibration import DEFAULT_CALIBRATION, Calibration, HwCal, load_calibration
from server.plant.hardware_kernel import (
    R_FAULT,
    examples,
    hw_kernel,
    hw_read,
    hw_write,
    library_exports,
)
from server.plant.kernels import plant_library, read_kernel, write_kernel
from server.plant.protocol import (
    CMD_CLEAR_FAULT,
    CMD_ENABLE,
    ST_FAULT,
    ST_WATCHDOG,
    SUPPORTED,
    VERSION,
    Command,
    Hello,
    ProtocolError,
    Status,
    decode,
    seq_newer,
)
from server.plant.sensors import ENC_STATE

log = logging.getLogger(__name__)

MAX_CMD_LAG = 10  # ticks (identification's MAX_LAG): older is of another session's start
MAX_BEHIND = 10  # statuses waiting for their ticks: more, and the host re-locks to the newest
CLEAR_FOR_S = 0.1  # after a reset, ask the box to clear its latched faults this long


def parse_hostport(text: str, *, any_port: bool = False) -> tuple[str, int]:
    """'HOST:PORT' (IPv6 as [::1]:PORT) → (host, port), or ValueError saying what is wrong.
    any_port allows port 0 (listen on a free one)."""
    host, sep, port = text.rpartition(":")
    if not sep or not host:
        raise ValueError(f"'{text}' is not HOST:PORT (e.g. 192.168.1.50:5005)")
    host = host.strip("[]")
    try:
        p = int(port)
    except ValueError:
        raise ValueError(f"'{text}': port '{port}' is not a number") from None
    if not (0 if any_port else 1) <= p <= 65535:
        raise ValueError(f"'{text}': port {p} is outside 1..65535")
    return host, p


class HardwareConfig(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    io: str  # HOST:PORT of the I/O box
    calibration: Path = DEFAULT_CALIBRATION
    control_dt: Annotated[float, Field(gt=0.0, le=0.1, allow_inf_nan=False)] = 0.001


class HardwarePlant(Plant):
    command_lag_ticks = 1

    def __init__(self, config: HardwareConfig, calibration: Calibration | None = None) -> None:
        self.config = config
        self.cal = calibration
        self.sock: socket.socket | None = None
        self.box: tuple[str, int] | None = None
        self.version = 0
        self.box_watchdog_ms = 0
        self._reset_counters()
        self._last: Status | None = None  # the status taken (this tick's or the last one's)
        self._ahead: list[Status] = []  # arrived before their ticks (after a host stall)
        self._want: int | None = None  # the box tick this host tick is locked to
        self._t_poll = 0.0  # when the last tick polled (monotonic s): was this one on time?
        self.enc_state = np.zeros(ENC_STATE)  # the joint-speed estimate (sensors.py)
        # The kernel's arrays: the newest reading (held between statuses), the
        # calibration and the command's D/A codes (HwKernel below).
        self.held = np.zeros(size(KernelReading))
        self.dac = np.zeros(4)
        self.refused = np.zeros(2)  # hw_write's FAULT_NONFINITE and joint slot + 1
        self._cal = np.zeros(size(HwCal))
        self._args = (self.held, self._cal, self.dac, self.refused)
        self._scratch: tuple[np.ndarray, ...] | None = None
        self._stamped = False
        self._arrival_ns: int | None = None  # the newest status taken this tick arrived

    def _reset_counters(self) -> None:
        self.lost = self.late = self.dup = self.ooo = self.bad = 0
        self.fault = 0
        self.fault_joint = 0
        self._clear_until = 0.0
        self._seq = 0
        self._t_last_rx = time.monotonic()

    @property
    def control_dt(self) -> float:
        return self.config.control_dt

    # -- lifecycle --------------------------------------------------------------------

    def configure(self) -> None:
        if self.cal is None:
            self.cal = load_calibration(self.config.calibration)
        self._cal[:] = self.cal.flat()
        try:
            host, port = parse_hostport(self.config.io)
            info = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)[0]
        except (ValueError, OSError) as exc:
            raise PlantError(f"--io {self.config.io}: {exc}") from None
        family, _t, _p, _c, addr = info
        self.box = (addr[0], addr[1])
        # A box on loopback is answered on loopback only; else on any address.
        if ipaddress.ip_address(addr[0]).is_loopback:
            bind_host = addr[0]
        else:
            bind_host = "::" if family == socket.AF_INET6 else "0.0.0.0"
        sock = socket.socket(family, socket.SOCK_DGRAM)
        sock.bind((bind_host, 0))
        sock.setblocking(False)
        self._stamped = stamp_arrivals(sock)
        self.sock = sock
        self._handshake()
        hardware_library()  # its compiled codec loaded now, not where the watchdog counts

    def _handshake(self) -> None:
        """HELLO until the box answers with the version both speak (blocking: start-up only)."""
        assert self.sock is not None and self.cal is not None and self.box is not None
        hello = Hello(VERSION, min(SUPPORTED), max(SUPPORTED)).pack()
        t_end = time.monotonic() + self.cal.link.connect_timeout_s
        while time.monotonic() < t_end:
            self.sock.sendto(hello, self.box)
            t_try = time.monotonic() + 0.1
            while time.monotonic() < t_try:
                for pkt, _arrival in self._recv_all():
                    if isinstance(pkt, Hello):
                        if pkt.version == 0:
                            raise PlantError(
                                f"the I/O box at {self.config.io} speaks protocol versions "
                                f"{pkt.lowest}..{pkt.highest}, this console {SUPPORTED}: "
                                "update one of them"
                            )
                        self.version, self.box_watchdog_ms = pkt.version, pkt.watchdog_ms
                        log.info(
                            "I/O box at %s: protocol v%d, watchdog %d ms",
                            self.config.io,
                            pkt.version,
                            pkt.watchdog_ms,
                        )
                        return
                time.sleep(0.005)
        raise PlantError(
            f"no I/O box answers at {self.config.io} within "
            f"{self.cal.link.connect_timeout_s} s: check the address, the network and that "
            "the box is powered (or start `trep emulator --listen HOST:PORT`)"
        )

    def activate(self) -> None:
        """Zero command and clear the box's latched faults; the arm stays where it is."""
        if self.sock is None:
            self.configure()
        self.fault = 0
        self._t_last_rx = time.monotonic()
        self._clear_until = time.monotonic() + CLEAR_FOR_S
        self._want = None  # (re-locked to the newest status at the next tick)
        self._send((0, 0, 0, 0))
        if self._last is None:  # the first reading must be a real one
            t_end = time.monotonic() + self.cal.link.connect_timeout_s  # type: ignore[union-attr]
            while self._last is None and time.monotonic() < t_end:
                self._poll()
                if self._last is None:
                    time.sleep(0.001)
                    self._send((0, 0, 0, 0))
            if self._last is None:
                raise PlantError(f"the I/O box at {self.config.io} sends no status")

    def clear_faults(self) -> None:
        """Ours at once; the box's through the next commands (CMD_CLEAR_FAULT)."""
        self.fault = self.fault_joint = 0
        self.refused[:] = 0.0
        self._t_last_rx = time.monotonic()
        self._clear_until = time.monotonic() + CLEAR_FOR_S

    # -- the kernel: the compiled tick reads `held` and writes `dac` ---------------------

    def prepare(self, ticks: int = 1) -> None:
        """Take in what the box sent (each status through the compiled codec and
        joint-speed estimate); count a tick with none, and fault on a long silence."""
        self._arrival_ns = None
        fresh = self._poll()
        if fresh:
            self._want = (self._last.seq + 1) & 0xFFFFFFFF  # type: ignore[union-attr]
        elif self._want is not None:
            self._want = (self._want + ticks) & 0xFFFFFFFF
        lag = (self._seq - self._last.cmd_seq) & 0xFFFFFFFF if fresh and self._last else -2
        self.io_cmd_lag = float(lag + 1) if 0 <= lag < MAX_CMD_LAG else math.nan  # (_seq: sent)
        if not fresh:
            self.late += 1
            silent_ms = (time.monotonic() - self._t_last_rx) * 1e3
            if silent_ms >= self.cal.link.fault_after_ms and not self.fault:  # type: ignore[union-attr]
                self.fault = FAULT_SILENT
                log.error(
                    "I/O box silent for %.0f ms (last status seq %s): fault; arms stopped "
                    "until a reset",
                    silent_ms,
                    self._last.seq if self._last else None,
                )
        self.held[R_FAULT] = float(self.fault != 0)

    def kernel_args(self) -> tuple[Any, ...]:
        return self._args

    def beat_error_ns(self, t_start_ns: int) -> int:
        return beat_error_ns(t_start_ns, self._arrival_ns)

    def finish(self, ticks: int = 1) -> None:
        """Send the command the compiled write left in `dac` (zero while faulted: a
        non-finite command it refused is a fault)."""
        if self.refused[0] and not self.fault:
            self.fault, self.fault_joint = FAULT_NONFINITE, int(self.refused[1])
            log.error(
                "plant fault: %s; arms stopped until a reset",
                fault_text(self.fault, self.fault_joint),
            )
        self._send(tuple(int(c) for c in self.dac) if not self.fault else (0, 0, 0, 0))

    def scratch_args(self) -> tuple[Any, ...]:
        # Copies: a throwaway tick reads the same numbers and writes codes nobody sends.
        if self._scratch is None:
            self._scratch = tuple(a.copy() for a in self._args)
        self._scratch[0][:] = self.held
        return self._scratch

    def read(self) -> Reading:
        r = read_kernel(self, hardware_library())
        slots = (0, 1, 3, 4)
        q, dq = tuple(r.q[i] for i in slots), tuple(r.dq[i] for i in slots)
        t = self._last.t_us / 1e6 if self._last is not None else 0.0
        return Reading(t, q, dq, r.defl, None)  # type: ignore[arg-type]

    def write(self, dq_cmd: Sequence[float]) -> None:
        write_kernel(self, hardware_library(), dq_cmd)

    def _send(self, dac: tuple[int, ...]) -> None:
        assert self.sock is not None and self.box is not None
        self._seq = (self._seq + 1) & 0xFFFFFFFF
        flags = CMD_ENABLE if not self.fault else 0
        if time.monotonic() < self._clear_until:
            flags |= CMD_CLEAR_FAULT
        pkt = Command(self._seq, time.monotonic_ns() // 1000, dac, flags).pack()  # type: ignore[arg-type]
        try:
            self.sock.sendto(pkt, self.box)
        except OSError:
            pass  # a full or unreachable link: the box's watchdog and our silence timer act

    def deactivate(self) -> None:
        if self.sock is None:
            return
        for _ in range(3):  # disabled, zero: the box stops the drivers at once
            self._seq = (self._seq + 1) & 0xFFFFFFFF
            pkt = Command(self._seq, time.monotonic_ns() // 1000, (0, 0, 0, 0), 0).pack()
            try:
                self.sock.sendto(pkt, self.box)  # type: ignore[arg-type]
            except OSError:
                break

    def close(self) -> None:
        self.deactivate()
        if self.sock is not None:
            self.sock.close()
            self.sock = None

    def sensor_state_into(self, out: np.ndarray) -> None:
        out[:ENC_STATE] = self.enc_state
        out[ENC_STATE] = np.nan  # the gauge's code is read as it comes: no filter here

    def diagnostics(self) -> tuple[float, ...]:
        silent_ms = (time.monotonic() - self._t_last_rx) * 1e3
        return (
            self.fault,
            self.lost,
            self.late,
            self.dup,
            self.ooo,
            self.bad,
            silent_ms,
            self.fault_joint,
        )

    # -- receiving --------------------------------------------------------------------

    def _recv_all(self) -> list[tuple[Hello | Command | Status, int | None]]:
        """What arrived, each with its arrival (monotonic ns) where the kernel stamps it."""
        out = []
        assert self.sock is not None
        while True:
            try:
                if self._stamped:
                    data, addr, arrival = recv_stamped(self.sock, 256)
                else:
                    (data, addr), arrival = self.sock.recvfrom(256), None
            except BlockingIOError:
                return out
            except OSError:  # e.g. ICMP port unreachable surfaced on a later recv
                return out
            if (addr[0], addr[1]) != self.box:
                self.bad += 1  # foreign sender
                continue
            try:
                out.append((decode(data), arrival))
            except ProtocolError:
                self.bad += 1

    def _poll(self) -> bool:
        """Take in what arrived; True if this tick's own status came (see `_own`)."""
        for pkt, arrival in self._recv_all():
            if not isinstance(pkt, Status):
                if not isinstance(pkt, Hello):
                    self.bad += 1
                continue
            newest = self._ahead[-1] if self._ahead else self._last
            if newest is not None:
                if pkt.seq == newest.seq:
                    self.dup += 1
                    continue
                if not seq_newer(pkt.seq, newest.seq):
                    self.ooo += 1
                    continue
                self.lost += ((pkt.seq - newest.seq) & 0xFFFFFFFF) - 1
            self._arrived(pkt)
            self._ahead.append(pkt)
            self._arrival_ns = arrival
        now = time.monotonic()
        on_time = 0.5 <= (now - self._t_poll) / self.config.control_dt <= 1.5
        self._t_poll = now
        st = self._own(on_time)
        if st is None:
            return False
        self._take(st)
        return True

    def _own(self, on_time: bool) -> Status | None:
        """The newest status on a tick that came on time; on a late tick and the quick
        ones that catch up after it, the status of the box tick each is locked to (the
        one after the last taken), so the statuses that came in a burst are taken one
        by one, each with the command the box really held, and a recording's rows stay
        one box tick apart.  Taking the newest there, a calibration run's fit lost K_b
        and the payload on a loaded machine.  Re-locked to the newest when the statuses
        run behind the host (nothing to take but passed ones) or far ahead of it."""
        ahead = self._ahead
        if not ahead:
            return None
        want = self._want
        if not on_time and want is not None and len(ahead) <= MAX_BEHIND:
            rest = [st for st in ahead if not seq_newer(want, st.seq)]  # (not yet passed)
            if rest:
                self._ahead = rest
                return rest.pop(0) if rest[0].seq == want else None  # (None: this one lost)
        st = ahead[-1]
        ahead.clear()
        return st

    def _arrived(self, st: Status) -> None:
        """What a status says at once, whichever tick it is for: the box answers, and its
        faults stop the arms now."""
        self._t_last_rx = time.monotonic()
        if (
            st.flags & (ST_WATCHDOG | ST_FAULT)
            and not self.fault
            and time.monotonic() >= self._clear_until
        ):
            self.fault = FAULT_WATCHDOG if st.flags & ST_WATCHDOG else FAULT_BOX
            log.error(
                "I/O box reports %s: arms stopped until a reset",
                "its watchdog tripped" if st.flags & ST_WATCHDOG else "a fault",
            )

    def _take(self, st: Status) -> None:
        last = self._last
        dt = (st.t_us - last.t_us) / 1e6 if last is not None else 0.0
        hardware_library().take_status(
            self._cal,
            self.enc_state,
            self.held,
            np.array(st.enc, dtype=np.float64),
            float(st.adc),
            dt,
        )
        self._last = st


# -- the compiled kernel's parts (plant/hardware_kernel.py) -------------------------------

HardwarePlant.kernel = PlantKernel("hardware", hw_kernel, hw_read, hw_write, False, examples)


def hardware_library() -> ModuleType:
    """The hardware plant's compiled read and write, its codec and speed estimate."""
    return plant_library(HardwarePlant.kernel, library_exports)
