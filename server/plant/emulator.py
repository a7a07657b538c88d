"""The I/O-box emulator (`trep emulator`): the MuJoCo plant behind the UDP protocol.

It plays the testbed's real-time I/O box and motor drivers: a free-running 1 kHz
loop samples the encoders (counts) and the strain gauge (ADC codes), sends a
status to the host, takes the newest command (DAC codes → joint-speed commands
for the velocity servos) and steps the physics.  Like the real box it has a
watchdog: no valid command for `link.watchdog_ms` zeroes the outputs and latches
until the host clears it.  Faults can be injected: packet loss (both ways), a
delay on the status packets, a box that goes dead after a while.
"""

from __future__ import annotations

import heapq
import logging
import random
import socket
import threading
import time
from pathlib import Path
from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field

from server.errors import PlantError
from server.plant.beat import recv_stamped, stamp_arrivals
from server.plant.calibration import DEFAULT_CALIBRATION, Calibration, load_calibration
from server.plant.hardware import parse_hostport
from server.plant.protocol import (
    CMD_CLEAR_FAULT,
    CMD_ENABLE,
    ST_ENABLED,
    ST_WATCHDOG,
    SUPPORTED,
    Command,
    Hello,
    ProtocolError,
    Status,
    choose_version,
    decode,
    seq_newer,
)
from server.plant.sim import SimConfig, SimPlant, sim_library
from server.realtime import lock_memory, realtime_priority

log = logging.getLogger(__name__)


class EmulatorConfig(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    listen: str = "127.0.0.1:5005"
    calibration: Path = DEFAULT_CALIBRATION
    loss: Annotated[float, Field(ge=0.0, lt=1.0)] = 0.0  # drop probability, each way
    delay_ms: Annotated[float, Field(ge=0.0, le=1000.0)] = 0.0  # added to every status
    dead_after_s: Annotated[float, Field(gt=0.0)] | None = None  # then silent for good
    seed: int = 0
    sim: SimConfig = Field(default_factory=SimConfig)


class IOBoxEmulator:
    """start() runs the box in a thread; stop() ends it.  Counters are public."""

    def __init__(self, config: EmulatorConfig, calibration: Calibration | None = None) -> None:
        self.config = config
        self.cal = calibration or load_calibration(config.calibration)
        host, port = parse_hostport(config.listen, any_port=True)
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        self.sock = socket.socket(family, socket.SOCK_DGRAM)
        self.sock.bind((host, port))
        self.sock.setblocking(False)
        self._stamped = stamp_arrivals(self.sock)
        self.address = self.sock.getsockname()[:2]
        self.plant = SimPlant(config.sim)
        self.plant.configure()
        self.plant.activate()
        sim_library()  # the plant's compiled read and write loaded before the first period
        self.dt = self.plant.control_dt
        self._rng = random.Random(config.seed)
        self.peer: tuple[str, int] | None = None
        self.seq = 0
        self.cmd: Command | None = None
        self.t_cmd = 0.0
        self.watchdog = False
        self.dead = False
        self.rx = self.tx = self.bad = self.dropped = self.dup = self.ooo = 0
        self._beating = threading.Event()  # set by the beat thread once it runs
        self.max_gap_ms = 0.0  # longest time between two box ticks (a stalled beat)
        self._delayed: list[tuple[float, int, bytes]] = []
        self._waiting: list[tuple[float, Command]] = []  # (arrival, command) read, not yet due
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # -- lifecycle --------------------------------------------------------------------

    def start(self) -> None:
        """Returns once the box beats: its scheduling and memory locking (tens of ms in
        a large process) are done, so a packet sent now is read within a period."""
        self._thread = threading.Thread(target=self.run, name="trep-iobox", daemon=True)
        self._thread.start()
        if not self._beating.wait(10.0):
            raise PlantError("the I/O-box emulator did not start beating within 10 s")

    def set_dead(self, dead: bool) -> None:
        """A box that stops answering (power, cable) — and, with False, comes back."""
        self.dead = dead

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
        self.sock.close()

    def run(self) -> None:
        # Below the control loop's priority: the host's loop comes first, then the box.
        log.info("I/O box scheduling: %s, %s", realtime_priority(5), lock_memory())
        self._beating.set()
        period = self.dt
        t0 = time.monotonic()
        deadline = t0
        k = 0
        last_report = t0
        prev = t0
        while not self._stop.is_set():
            now = time.monotonic()
            self.max_gap_ms = max(self.max_gap_ms, (now - prev) * 1e3)
            prev = now
            if self.config.dead_after_s is not None and now - t0 >= self.config.dead_after_s:
                if not self.dead:
                    log.warning("emulated I/O box goes dead (as asked): silent from now on")
                self.dead = True
            self.tick(now, deadline)
            k += 1
            deadline += period
            if now - deadline > 20 * period:  # far behind (stopped, starved): re-anchor
                deadline = now + period
            pause = deadline - time.monotonic()
            if pause > 0:
                time.sleep(pause)
            if now - last_report >= 10.0:
                last_report = now
                log.info(
                    "I/O box: %d commands in, %d status out, %d bad, %d dropped, "
                    "longest beat gap %.1f ms, watchdog %s",
                    self.rx,
                    self.tx,
                    self.bad,
                    self.dropped,
                    self.max_gap_ms,
                    "TRIPPED" if self.watchdog else "ok",
                )

    # -- one box tick -----------------------------------------------------------------

    def tick(self, now: float, due: float | None = None) -> None:
        """One box tick, due at `due` (monotonic s; `now` if not given).  Run late (the
        emulator's process was descheduled), it takes only the commands that had
        arrived by then, as a box ticking on time would have: applying the newest of
        a stall's backlog to the stalled ticks drove them with commands from their
        future, which a fit through the emulator took for the robot's dynamics."""
        cal = self.cal
        due = now if due is None else due
        if not self.dead:
            self._receive(now)
        self._apply_arrived(due)
        if self.peer is not None and due - self.t_cmd > cal.link.watchdog_ms / 1e3:
            if not self.watchdog:
                log.warning(
                    "I/O box watchdog: no command for %d ms, outputs zeroed", cal.link.watchdog_ms
                )
            self.watchdog = True
        enabled = (
            self.cmd is not None
            and self.cmd.flags & CMD_ENABLE
            and not self.watchdog
            and not self.dead
        )
        dq = (
            tuple(cal.velocity(c, j) for j, c in enumerate(self.cmd.dac))  # type: ignore[union-attr]
            if enabled
            else (0.0,) * 4
        )
        r = self.plant.read()
        assert r.truth is not None
        status = Status(
            self.seq,
            self.cmd.seq if self.cmd is not None else 0,
            round(r.t * 1e6),
            cal.counts(r.truth.q),
            cal.adc_code(r.defl, r.t),
            (ST_ENABLED if enabled else 0) | (ST_WATCHDOG if self.watchdog else 0),
        )
        self.seq = (self.seq + 1) & 0xFFFFFFFF
        if not self.dead and self.peer is not None:
            self._send(status.pack(), now)
        self._flush_delayed(now)
        self.plant.write(dq)

    def _receive(self, now: float) -> None:
        while True:
            try:
                if self._stamped:
                    data, addr, stamp = recv_stamped(self.sock, 256)
                else:
                    (data, addr), stamp = self.sock.recvfrom(256), None
            except (BlockingIOError, OSError):
                return
            arrival = now if stamp is None else stamp / 1e9
            try:
                pkt = decode(data)
            except ProtocolError:
                self.bad += 1
                continue
            if isinstance(pkt, Hello):
                version = choose_version(pkt.lowest, pkt.highest)
                self.sock.sendto(
                    Hello(
                        version, min(SUPPORTED), max(SUPPORTED), self.cal.link.watchdog_ms
                    ).pack(),
                    addr,
                )
                if version:
                    self.peer = (addr[0], addr[1])
                    self.t_cmd = arrival
                    self.cmd = None  # a new host session: its sequence numbers start afresh
                    self._waiting.clear()
                    log.info("host %s:%d connected (protocol v%d)", addr[0], addr[1], version)
                continue
            if not isinstance(pkt, Command) or (addr[0], addr[1]) != self.peer:
                self.bad += 1  # a status sent to us, or a stranger's command
                continue
            if self._rng.random() < self.config.loss:
                self.dropped += 1
                continue
            self.rx += 1
            self._waiting.append((arrival, pkt))

    def _apply_arrived(self, due: float) -> None:
        """The commands that had arrived by `due`, in order (the later ones wait)."""
        waiting = self._waiting
        while waiting and waiting[0][0] <= due:
            arrival, pkt = waiting.pop(0)
            if self.cmd is not None and pkt.seq == self.cmd.seq:
                self.dup += 1
                continue
            if self.cmd is not None and not seq_newer(pkt.seq, self.cmd.seq):
                self.ooo += 1
                continue
            self.cmd = pkt
            self.t_cmd = arrival
            if pkt.flags & CMD_CLEAR_FAULT and self.watchdog:
                self.watchdog = False
                log.info("I/O box: host cleared the watchdog fault")

    def _send(self, data: bytes, now: float) -> None:
        if self._rng.random() < self.config.loss:
            self.dropped += 1
            return
        if self.config.delay_ms > 0:
            heapq.heappush(self._delayed, (now + self.config.delay_ms / 1e3, self.seq, data))
            return
        self._sendto(data)

    def _flush_delayed(self, now: float) -> None:
        while self._delayed and self._delayed[0][0] <= now:
            self._sendto(heapq.heappop(self._delayed)[2])

    def _sendto(self, data: bytes) -> None:
        try:
            self.sock.sendto(data, self.peer)  # type: ignore[arg-type]
            self.tx += 1
        except OSError:
            pass  # the host is gone; its watchdog counterpart is ours
