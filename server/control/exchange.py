"""Latest-value exchange between the server and the control loop (SPEC §6).

Shared-memory blocks, each guarded by a seqlock: the writer makes the counter odd,
writes, makes it even; a reader copies and retries if the counter moved.  Neither
side ever blocks on the other: the loop reads the newest operator input and
modes and publishes its newest state; a slow reader simply sees a newer value
(latest wins).  One writer per block.

Blocks (float64 slots):
- input   (server → loop): seq, receipt time, axes, buttons, pad connected
- modes   (server → loop): version + JSON of the ControlConfig
- control (server → loop): e-stop, reset and disturbance request counters, server
  heartbeat, the disturbance's base-velocity step
- state   (loop → server): the §8.2 log row and loop status
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from multiprocessing import shared_memory
from typing import Any

import numpy as np

from server.control.config import N_STATE
from server.control.plan import PLAN_SIZE
from server.plant.base import DIAG_FIELDS, SENSOR_STATE
from server.signals import N_AXES, N_BUTTONS, ROW_COLUMNS

# input block layout
IN_SEQ, IN_T_RECV, IN_T_BROWSER, IN_CONNECTED = 0, 1, 2, 3
IN_AXES = 4
IN_BUTTONS = IN_AXES + N_AXES
IN_SIZE = IN_BUTTONS + N_BUTTONS

# control block layout
CT_ESTOP, CT_RESET, CT_HEARTBEAT, CT_SHUTDOWN, CT_DISTURB, CT_DISTURB_V = 0, 1, 2, 3, 4, 5
CT_POSTURE = 6  # where a reset travels: its index in control/config.py POSTURES
CT_SIZE = 7

# loop status fields after the log row
STATUS_FIELDS = (
    "loop_tick",  # ticks since start
    "loop_hz",  # measured over the last second
    "overruns",  # ticks that started later than one period after their deadline
    "tick_p99_us",  # the tick: plant read, controllers, limits, plant write; last second
    "jitter_p99_us",  # start lateness vs the absolute deadline, last second
    "input_seq",  # last operator-input sequence number applied
    "input_age_ms",  # age of that input when applied (server receipt → use)
    "stale",  # 1 while the input is older than the staleness limit
    "modes_version",  # last mode set applied
    "modes_rejected",  # last mode set the loop refused (its reason: Exchange.reply)
    "heartbeat_ns",  # monotonic time of the last tick
    "pid",
    "stopped_reason",  # STOP_* code (0 = running)
    "armed",  # 0 after a start or an e-stop reset until the deadman is seen released
    "home_progress",  # 0 → 1 while a reset drives the arms home; −1 otherwise
    "server_stalls",  # times the server's heartbeat stopped for server_timeout_s
    "plan_state",  # a committed plan (control/plan.py): idle, running, done, aborted
    "plan_reason",  # why it was aborted (WHY_*)
    "plan_dev_mm",  # the tip's distance from the planned path now
    "plan_dev_max_mm",  # …and the largest of the plan so far
    "plan_version",  # the plan these are about
    *DIAG_FIELDS,  # the plant backend's link and fault figures
)
STOP_NONE, STOP_SIGNAL, STOP_SERVER_LOST, STOP_ERROR, STOP_REQUESTED = 0, 1, 2, 3, 4
STOP_NAMES = {
    STOP_NONE: "running",
    STOP_SIGNAL: "signal",
    STOP_SERVER_LOST: "server lost",
    STOP_ERROR: "error",
    STOP_REQUESTED: "stop requested",
}
ST_STATUS = len(ROW_COLUMNS)
# After the status: what the loop had just before the row's tick, the controllers'
# state and the plant's sensor filters: what the ground's twin starts from (SPEC §12).
ST_PRE = ST_STATUS + len(STATUS_FIELDS)
ST_SIZE = ST_PRE + N_STATE + SENSOR_STATE

MODES_BYTES = 16384
REPLY_BYTES = 1024  # the loop's reason for refusing a mode set, after the document

# Recording ring (loop → recorder): every tick's log row plus the operator input the
# loop applied, so a recording replays exactly.  16 s of ticks at 1 kHz.
# `events` holds the server's requests the loop applied before this tick (EV_* bits),
# `modes_version` the mode set in force: a replay applies them at the same ticks.
RING_FIELDS = (
    "input_seq",
    "stale",
    "armed",
    "connected",
    *(f"ax{i}" for i in range(N_AXES)),
    *(f"b{i}" for i in range(N_BUTTONS)),
    "events",
    "modes_version",
    # the box's word on the step from this tick's reading (Plant.io_cmd_lag): the command
    # of the row io_cmd_lag before drives it; NaN without a box or a fresh status
    "io_cmd_lag",
)
EV_ESTOP, EV_RESET, EV_DISTURB = 1, 2, 4  # EV_DISTURB: a training task's base kick (§13)
EV_READY = 8  # with EV_RESET: that reset travels to the ready posture
RING_ROW = len(ROW_COLUMNS) + len(RING_FIELDS)
RING_SLOTS = 16384

# Timing histograms (loop → bench): every tick since the loop started, in 1 µs bins
# (the last bin holds everything longer), so a percentile is over every tick of a
# window, not a median of per-second figures.
HIST_BINS = 20_000
# the tick (plant read → controllers → limits → plant write: SPEC §9's tick_p99_us);
# start lateness against the absolute deadline; the period's whole work (the server's
# requests, modes and input read, then the tick)
HIST_TICK, HIST_LATE, HIST_WORK = 0, 1, 2
N_HIST = 3


class _Seqlock:
    """A float64 array in shared memory with a seqlock counter in slot 0."""

    def __init__(self, shm: shared_memory.SharedMemory, n: int) -> None:
        self.shm = shm
        self._a = np.ndarray((n + 1,), dtype=np.float64, buffer=shm.buf)

    def _begin(self) -> float:
        # A writer killed mid-write (kill -9 of the control process) leaves the counter
        # odd; counting on from there would invert it for its successor, and readers
        # would then only ever see torn or no data.  Every write starts from even.
        a = self._a
        s = a[0] + 1.0 if a[0] % 2.0 else a[0]
        a[0] = s + 1.0  # odd: writing
        return s

    def write(self, values) -> None:
        s = self._begin()
        self._a[1:] = values
        self._a[0] = s + 2.0  # even: done

    def write_at(self, index: int, value: float) -> None:
        s = self._begin()
        self._a[1 + index] = value
        self._a[0] = s + 2.0

    def read(self, tries: int = 100) -> np.ndarray | None:
        a = self._a
        for _ in range(tries):
            s1 = a[0]
            if s1 % 2.0:
                continue
            out = a[1:].copy()
            if a[0] == s1:
                return out
        return None  # a writer kept it busy: the caller keeps its previous value

    @property
    def version(self) -> float:
        return float(self._a[0])


@dataclass
class ExchangeNames:
    """What a child process needs to attach to the blocks."""

    input: str
    control: str
    state: str
    modes: str
    ring: str
    hist: str
    plan: str


class Exchange:
    """All blocks; `create()` in the server, `attach(names)` in the loop."""

    def __init__(self, shms: dict[str, shared_memory.SharedMemory], owner: bool) -> None:
        self._shms = shms
        self._owner = owner
        self.input = _Seqlock(shms["input"], IN_SIZE)
        self.control = _Seqlock(shms["control"], CT_SIZE)
        self.state = _Seqlock(shms["state"], ST_SIZE)
        self.plan = _Seqlock(shms["plan"], PLAN_SIZE)  # a committed plan (server → loop)
        self._modes = np.ndarray((MODES_BYTES + 16,), dtype=np.uint8, buffer=shms["modes"].buf)
        # ring: [write count][slots × row]; one writer (the loop), readers copy behind it
        self._ring_count = np.ndarray((1,), dtype=np.float64, buffer=shms["ring"].buf)
        self._ring = np.ndarray(
            (RING_SLOTS, RING_ROW), dtype=np.float64, buffer=shms["ring"].buf, offset=8
        )
        self._modes_hdr = np.ndarray((2,), dtype=np.float64, buffer=shms["modes"].buf)
        self._reply = np.ndarray(
            (REPLY_BYTES,), dtype=np.uint8, buffer=shms["modes"].buf, offset=MODES_BYTES + 16
        )
        # counts only go up and one writer adds to them: no lock; a reader copies
        self.hist = np.ndarray((N_HIST, HIST_BINS), dtype=np.float64, buffer=shms["hist"].buf)

    @classmethod
    def create(cls) -> Exchange:
        sizes = {"input": IN_SIZE, "control": CT_SIZE, "state": ST_SIZE, "plan": PLAN_SIZE}
        shms = {
            k: shared_memory.SharedMemory(create=True, size=8 * (n + 1)) for k, n in sizes.items()
        }
        shms["modes"] = shared_memory.SharedMemory(create=True, size=MODES_BYTES + 16 + REPLY_BYTES)
        shms["ring"] = shared_memory.SharedMemory(create=True, size=8 * (1 + RING_SLOTS * RING_ROW))
        shms["hist"] = shared_memory.SharedMemory(create=True, size=8 * N_HIST * HIST_BINS)
        for s in shms.values():
            s.buf[:] = bytes(len(s.buf))
        return cls(shms, owner=True)

    @classmethod
    def attach(cls, names: ExchangeNames) -> Exchange:
        shms = {
            k: shared_memory.SharedMemory(name=getattr(names, k))
            for k in ("input", "control", "state", "modes", "ring", "hist", "plan")
        }
        # The loop is spawned by the server's multiprocessing context and shares its
        # resource tracker, so attaching registers nothing new; only the creator unlinks.
        return cls(shms, owner=False)

    @property
    def names(self) -> ExchangeNames:
        return ExchangeNames(**{k: s.name for k, s in self._shms.items()})

    # -- modes: a versioned JSON document -----------------------------------------------

    def publish_modes(self, config: dict[str, Any]) -> int:
        data = json.dumps(config).encode()
        if len(data) > MODES_BYTES:
            raise ValueError("mode document too large")
        hdr = self._modes_hdr
        version = int(hdr[1]) + 1
        hdr[0] += 1.0
        self._modes[16 : 16 + len(data)] = np.frombuffer(data, dtype=np.uint8)
        self._modes[16 + len(data) : 16 + len(data) + 1] = 0
        hdr[1] = version
        hdr[0] += 1.0
        return version

    def modes_version(self) -> int:
        return int(self._modes_hdr[1])

    def read_modes(self) -> tuple[int, dict[str, Any]] | None:
        hdr = self._modes_hdr
        for _ in range(100):
            s1 = hdr[0]
            if s1 % 2.0:
                continue
            version = int(hdr[1])
            raw = bytes(self._modes[16:])
            if hdr[0] == s1:
                if version == 0:
                    return None
                return version, json.loads(raw.split(b"\0", 1)[0])
        return None

    def write_reply(self, text: str) -> None:
        """The loop's reason for refusing a mode set (written before the status field
        `modes_rejected` that tells the server to read it)."""
        data = text.encode()[: REPLY_BYTES - 1]
        self._reply[: len(data)] = np.frombuffer(data, dtype=np.uint8)
        self._reply[len(data)] = 0

    def read_reply(self) -> str:
        return bytes(self._reply).split(b"\0", 1)[0].decode(errors="replace")

    # -- recording ring -----------------------------------------------------------------

    def ring_reset(self) -> None:
        self._ring_count[0] = 0.0

    def ring_prefault(self) -> None:
        """Touch every ring page from this process once, before the timed loop: page
        faults then never land inside a tick."""
        self._ring[:] = 0.0

    def ring_push(self, k: int, row) -> None:
        """Tick k's row (loop side): written first, then the count that publishes it."""
        self._ring[k % RING_SLOTS] = row
        self._ring_count[0] = k + 1

    def ring_count(self) -> int:
        return int(self._ring_count[0])

    def ring_read(self, start: int, stop: int) -> np.ndarray:
        """Rows [start, stop) (reader side); the caller keeps stop - start <= RING_SLOTS."""
        if stop - start <= 0:
            return self._ring[0:0].copy()
        i, j = start % RING_SLOTS, stop % RING_SLOTS
        if i < j:
            return self._ring[i:j].copy()
        return np.concatenate((self._ring[i:], self._ring[:j]))

    # -- server side helpers ------------------------------------------------------------

    def beat(self) -> None:
        self.control.write_at(CT_HEARTBEAT, float(time.monotonic_ns()))

    def request(self, slot: int) -> None:
        cur = self.control.read()
        self.control.write_at(slot, (cur[slot] if cur is not None else 0.0) + 1.0)

    def request_reset(self, posture: int) -> None:
        """A reset, travelling to POSTURES[posture] (control/config.py)."""
        self.control.write_at(CT_POSTURE, float(posture))
        self.request(CT_RESET)

    def request_disturb(self, dx_b: float) -> None:
        """A step of the base's velocity (m/s), applied by the loop before its next tick."""
        self.control.write_at(CT_DISTURB_V, float(dx_b))
        self.request(CT_DISTURB)

    def close(self) -> None:
        for s in self._shms.values():
            try:
                s.close()
            except BufferError:  # a numpy view still alive: the OS frees it at exit
                pass
            if self._owner:
                try:
                    s.unlink()
                except FileNotFoundError:
                    pass


def hist_percentile(counts: np.ndarray, q: float) -> float:
    """The q-th percentile (0..100) of a 1 µs histogram, in µs (a bin's upper edge)."""
    total = counts.sum()
    if total <= 0:
        return float("nan")
    return float(np.searchsorted(np.cumsum(counts), q / 100.0 * total) + 1)
