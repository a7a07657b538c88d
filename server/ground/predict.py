"""The predictive display (SPEC §12): the phantom, computed on the ground.

Through a link of seconds the state shown is old (onboard time t − d_down) and the
operator's input lands late (t + d_up).  The phantom is the robot at the moment the
current input lands: the same compiled tick the loop runs (`run_ticks`) on a twin of
the model file, started from the last state that came down (the row, and the
controllers' state the loop had before that tick: its sign latches, filters,
observer, hold), with every input sent up since, each from the tick it lands on.

- A **re-sync** runs the whole window again from the newest confirmed state (a
  round trip of ticks: 8000 at 8 s); between re-syncs the phantom is only carried
  on to the new "now + d_up" with the newest inputs.  Re-syncs are due at 15 Hz (so
  that a late cycle or the CPU cap leaves ≥ 10), the phantom moves at ~30 Hz.  Where
  the twin foretold the confirmed state to the last bit (the sim, where nothing feeds
  the gauge's noise back) a re-sync would run again what it ran: its rows stand, and
  only the CPU of a comparison is spent.
- Every confirmed state that comes down is held against what the phantom showed for
  its onboard time: the error (tip, mm; x_b, mm) and its p95 are shown.
- The ticks run in a worker process (ground/phantom.py): the compiled call holds
  the GIL for milliseconds, and the server must pass the pad on within a few.

The twin is a noiseless sim of the model file, whichever the plant: on hardware the
error figure says how well the file matches the arms, and each re-sync pulls the
phantom back to what was measured, so it never drifts away.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from server.control.config import ControlConfig, InputConfig
from server.ground.accuracy import Accuracy
from server.ground.ensemble import LATE_QS, Predictor
from server.ground.twin import SHOWN
from server.ground.uplink import ModesSent, Sent, as_the_loop_takes, command_of, track
from server.signals import N_AXES, N_BUTTONS, ROW_COLUMNS

log = logging.getLogger(__name__)

_C = {name: i for i, name in enumerate(ROW_COLUMNS)}
CYCLE_S = 1.0 / 30.0  # the phantom is carried on at 30 Hz
RESYNC_S = 1.0 / 15.0  # and re-synced from the newest confirmed state at 15 Hz (≥ 10)
CPU_SHARE = 0.5  # the twin's CPU seconds per second, at most (SPEC §12: half a core)
ENSEMBLE_SHARE = 0.5  # and its band's ensemble's, beside it (SPEC §12: half a core more)
LATE_PRIOR = (-0.001, 0.002)  # the uplink's lateness about its median, s, until measured
# a band's member re-synced every 0.25 s at most (each of 8 every 2 s): one costs a
# round trip of ticks (40 ms at 8 s), and every 0.1 s they held the phantom's cycle
# past its 33 ms (p50 39 ms against 2.9 without the band)
MEMBER_RESYNC_S = 0.25
CPU_WINDOW_S = 1.0  # over the last second
KEPT_INPUTS = 4000  # inputs sent up, kept for the window (over 60 s at 60 Hz)
KEPT_MODES = 64  # mode sets sent up


# -- the phantom ------------------------------------------------------------------------


class Phantom:
    """Runs while the link delays anything: `step()` at ~30 Hz from a thread.

    `step` is given the newest state that came down (the snapshot the ground shows:
    its row, status and `pre`, the state before the row's tick) and the uplink's
    delay; `sent` holds the inputs sent up.  `latest` is the phantom, for
    telemetry (SPEC §12 `predicted`), `error` the figures of the phantom against what
    came down.  `ask` is the twin: ("sync", row, pre) and ("run", times, cmds, halts,
    n) → (the shown rows, the CPU seconds the run took)."""

    def __init__(
        self,
        ask: Callable[..., Any],
        icfg: Callable[[], InputConfig],
        clock: Callable[[], float] = time.monotonic,
        stale_s: float | None = None,
        members: int = 0,
    ) -> None:
        self.ask = ask
        self.members = members  # the band's ensemble (ground/ensemble.py); 0: no band
        # how late the uplink's recent deliveries were, s (ground/link.py `late`): the
        # phantom takes its inputs that much later, its band's members as late as they were
        self.lateness: Callable[[], Sequence[float]] | None = None
        self.late_s = 0.0
        # the lateness's LATE_QS quantiles about late_s; before it is measured, a tick or
        # two either way
        self.late_q = tuple(np.interp(LATE_QS, (0.0, 1.0), LATE_PRIOR))
        self.icfg = icfg
        self.clock = clock
        self.stale_s = stale_s  # the loop's staleness limit (None: a robot without one)
        self.sent: deque[Sent] = deque(maxlen=KEPT_INPUTS)
        self.modes: deque[ModesSent] = deque(maxlen=KEPT_MODES)
        self.latest: dict[str, Any] | None = None
        self._path: deque[np.ndarray] = deque()  # the phantom as shown: blocks of rows
        self.accuracy = Accuracy()
        self._synced_k: int | None = None  # the confirmed tick of the last re-sync
        self._t_sync = -math.inf
        self._end_t = -math.inf  # the session time the twin has reached
        self._offset = 0.0  # session time − monotonic time, from the newest confirmed state
        self._last_tk = -math.inf
        self.resync_cpu_s = 0.0  # the CPU seconds the last re-sync's run took
        self._spent: deque[tuple[float, float]] = deque()  # (when, CPU s) of each run
        self._ens_spent: deque[tuple[float, float]] = deque()  # … of the ensemble's
        self.member_cpu_s = 0.0  # the CPU seconds the last member's re-sync took
        self.member_resyncs = 0
        self.members_behind = members  # out of the band until re-synced (as the worker said)
        self._member_t = -math.inf
        self.resyncs = 0
        self.confirmed = 0  # re-syncs to a state the twin had to the last bit (nothing ran)
        self._noted = [0, 0]  # inputs, mode sets noted so far
        self._ran_noted = (0, 0)  # … when the twin last ran: what its rows were run with
        # something noted since landed where the twin had already run: its rows stand no
        # more (carried on, they did not take it), until the next re-sync runs
        self._untrue = False
        # re-syncs due but held back: no newer confirmed state yet, or the CPU cap
        self.held = {"no_newer_state": 0, "cpu_share": 0, "ensemble_cpu_share": 0}
        self.checking = True  # (off while a plan is previewed: the phantom shows a plan)
        self._clear = False
        self._new_link = False
        self.lock = threading.Lock()

    def note_input(
        self, lands: float | None, axes: Sequence[float], buttons: Sequence[float], connected: bool
    ) -> None:
        """An input sent up, landing onboard at `lands` (None: lost on the way)."""
        if lands is None:
            return
        self.note_sent(Sent(lands, *command_of(self.icfg(), axes, buttons, connected)))

    def note_sent(self, sent: Sent) -> None:
        """An input sent up, as the command it makes onboard (every one goes in here:
        the twin's rows stand only while it knows what was noted since it ran)."""
        with self.lock:
            self.sent.append(sent)
            self._noted[0] += 1

    def rewrite(self, before: float, sents: Sequence[Sent]) -> None:
        """What lands from `before` on is `sents` instead (a preview dropped, a committed
        plan's frames), in one step the phantom's thread never sees half done."""
        self._replace(lambda s: s.lands >= before, sents)

    def end_plan(self, at: float) -> None:
        """A cancel lands onboard at `at`: a plan still driving then stops there (its
        frames after it never run; the loop lets go, as at a plan's end)."""
        stop = command_of(self.icfg(), [0.0] * N_AXES, [0.0] * N_BUTTONS, True)
        self._replace(
            lambda s: s.planned and s.lands > at,
            [Sent(at, *stop, planned=True)],
            only_if_dropped=True,
        )

    def _replace(
        self, drop: Callable[[Sent], bool], sents: Sequence[Sent], only_if_dropped: bool = False
    ) -> None:
        with self.lock:
            keep = [s for s in self.sent if not drop(s)]
            if only_if_dropped and len(keep) == len(self.sent):
                return
            self.sent.clear()
            self.sent.extend([*keep, *sents])
            self._noted[0] += len(sents)
            self._synced_k, self._t_sync = None, -math.inf  # (the next step re-syncs)

    def _prune(self, confirmed: float) -> None:
        """(Under the lock.)  An input followed by one landed by the confirmed state
        (monotonic) is never in force in a run again: every run starts there or later;
        nor is one a plan overrode."""
        taken = as_the_loop_takes(self.sent)
        first = 0
        while first + 1 < len(taken) and taken[first + 1].lands <= confirmed:
            first += 1
        if first or len(taken) != len(self.sent):
            self.sent.clear()
            self.sent.extend(taken[first:])

    def note_modes(self, lands: float | None, version: int, doc: dict[str, Any]) -> None:
        """A mode set sent up, landing onboard at `lands` as `version`: the twin takes it
        at the tick it lands, not before (the robot acts on the old ones until then)."""
        if lands is not None:
            with self.lock:
                self.modes.append(ModesSent(lands, version, doc))
                self._noted[1] += 1

    def _modes_at(self, status: dict[str, Any], dt: float) -> tuple[int, Any, list[Any]]:
        """The version in force at the confirmed state, its document (None: not noted,
        so the twin's own), and the switches to come, (tick, version, doc): each newer
        set on its way up that the loop did not refuse."""
        v = int(status.get("modes_version", 0))
        refused = int(status.get("modes_rejected", 0))
        with self.lock:
            modes = list(self.modes)
        doc = None
        for m in modes:
            if m.version <= v:
                doc = m.doc
        # (the loop takes a set before the first tick that starts at or after it lands)
        switches = [
            (math.ceil(self._t(m.lands) / dt - 1e-6), m.version, m.doc)
            for m in modes
            if m.version > v and m.version != refused
        ]
        return v, doc, switches

    def forget(self) -> None:
        """The loop restarted or the modes changed: the next step re-syncs."""
        with self.lock:
            self._synced_k = None
            self._t_sync = -math.inf

    def new_link(self) -> None:
        """A new link: what the phantom is held against from here is the new link's
        (its figures start afresh, by the phantom's own thread at its next step)."""
        self._new_link = True

    def shows_plans(self, on: bool) -> None:
        """A plan's preview starts (on) or ends: what the phantom showed meanwhile was
        a plan, not a prediction, and is not held against what comes down."""
        self.checking = not on
        if not on:
            self._clear = True  # (by the phantom's own thread, at its next step)

    def step(self, snap: dict[str, Any] | None, up_s: float, dt: float) -> None:
        """One cycle: re-sync when due and a newer confirmed state is in, else carry
        the phantom on to now + up_s; then check what came down."""
        if snap is None or snap.get("pre") is None:
            self.latest = None
            return
        row, status = snap["row"], snap["status"]
        if self._clear:
            self._path.clear()
            self._clear = False
        if self._new_link:
            self.accuracy = Accuracy()
            self._new_link = False
        t_k = float(row[_C["t"]])
        if t_k < self._last_tk:  # a new session (the loop restarted): start afresh
            self._path.clear()
            self._end_t = -math.inf
            self.accuracy.restart()
            self.forget()
        self._last_tk = t_k
        self._offset = t_k - status["heartbeat_ns"] * 1e-9
        self._read_lateness()
        now = self.clock()
        target = now + up_s + self._offset + self.late_s
        k_conf = round(t_k / dt)
        t_k_mono = t_k - self._offset
        with self.lock:
            self._prune(t_k_mono - self.late_s)  # (an input lands late_s before it is taken)
            sent, modes = list(self.sent), list(self.modes)
            noted = (self._noted[0], self._noted[1])
        # (every other cycle: half a cycle's slack, or the clock's jitter makes it the third)
        due = now - self._t_sync >= RESYNC_S - 0.5 * CYCLE_S or self._synced_k is None
        version, doc, switches = self._modes_at(status, dt)
        if self._landed_behind(sent, modes, noted):
            self._untrue = True
        resync = False
        if due and k_conf == self._synced_k:
            self.held["no_newer_state"] += 1
        elif due and self._foretold(row, status):
            # (a re-sync from there would run again what the twin ran: its rows stand)
            self._synced_k, self._t_sync = k_conf, now
            self.resyncs += 1
            self.confirmed += 1
        elif due and not self._affords(now):
            self.held["cpu_share"] += 1
        else:
            resync = due
        if resync:
            self.ask("sync", row, snap["pre"], version, doc)
            armed = bool(status.get("armed", 1.0))
            times, cmds, halts = track(sent, self._t, t_k, armed, self.stale_s)
            n = max(round((target - t_k) / dt), 1)  # (rows t_k … the tick before target)
            got, self.resync_cpu_s, ens = self.ask(
                "run", times, cmds, halts, n, switches, self.late_q
            )
            self._ran_noted, self._untrue = noted, False
            self._spent.append((now, self.resync_cpu_s))
            self._ens_spent.append((now, ens))
            self._synced_k, self._t_sync = k_conf, now
            self.resyncs += 1
        else:
            # (to the tick before target, as a re-sync: the input sent now lands at target)
            n = round((target - self._end_t) / dt) - 1
            if n <= 0:
                self._check(row)
                return
            t0 = self._end_t + dt
            times, cmds, halts = track(sent, self._t, t0, True, self.stale_s)
            got, cpu, ens = self.ask("run", times, cmds, halts, n, switches, self.late_q)
            self._ran_noted = noted
            self._spent.append((now, cpu))
            self._ens_spent.append((now, ens))
        end = got[-1]
        self._end_t = float(end[0])
        new = got[got[:, 0] > self._shown_until()]
        if len(new):
            self._path.append(new)
        while self._path and self._path[0][-1, 0] < t_k - 1.0:
            self._path.popleft()
        latest: dict[str, Any] = {"t_onboard": round(self._end_t, 4)} | {
            name: float(end[1 + i]) for i, name in enumerate(SHOWN)
        }
        if self.members:
            latest["band"] = {
                name: round(float(v) * 1e3, 4) if math.isfinite(v) else None
                for name, v in zip(("tip_mm", "x_b_mm"), end[1 + len(SHOWN) :], strict=True)
            }
        self.latest = latest  # (whole: telemetry reads it from another thread)
        if self.members:
            self._resync_member(snap, version, doc, switches, sent, now)
        self._check(row)

    def ensemble_share(self, now: float | None = None) -> float:
        """The band's ensemble's CPU seconds per second, over the last second."""
        now = self.clock() if now is None else now
        return sum(c for t, c in list(self._ens_spent) if t > now - CPU_WINDOW_S) / CPU_WINDOW_S

    def _resync_member(
        self,
        snap: dict[str, Any],
        version: int,
        doc: Any,
        switches: list[Any],
        sent: list[Sent],
        now: float,
    ) -> None:
        """The next of the band's members set to the newest confirmed state and run to
        where the phantom is, within the ensemble's share of a core (measured: the CPU
        its runs took over the last second, and the last re-sync's like it again).  While
        members are out of the band (at the start, after a plan's preview ran them on the
        plan) one is re-synced every cycle the share allows, not every MEMBER_RESYNC_S."""
        due = self.members_behind > 0 or now - self._member_t >= MEMBER_RESYNC_S - 0.5 * CYCLE_S
        if not due:
            return
        if not _fits(self._ens_spent, self.member_cpu_s, ENSEMBLE_SHARE, now):
            self.held["ensemble_cpu_share"] += 1
            return
        row, status = snap["row"], snap["status"]
        armed = bool(status.get("armed", 1.0))
        times, cmds, halts = track(sent, self._t, float(row[_C["t"]]), armed, self.stale_s)
        self.member_cpu_s, self.members_behind = self.ask(
            "member", row, snap["pre"], version, doc, times, cmds, halts, switches, self.late_q
        )
        self._ens_spent.append((now, self.member_cpu_s))
        self._member_t = now
        self.member_resyncs += 1

    def _landed_behind(
        self, sent: list[Sent], modes: list[ModesSent], noted: tuple[int, int]
    ) -> bool:
        """Whether an input or a mode set noted since the twin last ran lands where it
        had already run (one sent as a cycle ran, landing on its last tick)."""
        for items, since in (
            (sent, noted[0] - self._ran_noted[0]),
            (modes, noted[1] - self._ran_noted[1]),
        ):
            # (+1e-9: the compiled run takes an input at a tick it lands within 1e-9 of)
            if since > 0 and any(self._t(m.lands) <= self._end_t + 1e-9 for m in items[-since:]):
                return True
        return False

    def _foretold(self, row: np.ndarray, status: dict[str, Any]) -> bool:
        """Whether a re-sync to this confirmed state would give the rows the twin has:
        it foretold the state to the last bit (on the sim, wherever nothing feeds the
        gauge's noise back), and its rows were run on what a re-sync would run on
        (nothing noted since it last ran landed where it had run; the robot armed, as
        its runs on from a re-sync take it)."""
        if self._synced_k is None or self._untrue or not status.get("armed", 1.0):
            return False
        return bool(self.ask("confirms", row))

    def _affords(self, now: float) -> bool:
        """Whether a re-sync like the last one keeps the worker within its share of a
        core over the last second (a long link's re-sync runs the whole round trip).
        CPU seconds, not wall: on a loaded machine wall time would grow with the load."""
        return _fits(self._spent, self.resync_cpu_s, CPU_SHARE, now)

    def _read_lateness(self) -> None:
        late = sorted(self.lateness()) if self.lateness is not None else []
        if len(late) < 10:
            return
        self.late_s = late[len(late) // 2]
        self.late_q = tuple(float(v) - self.late_s for v in np.quantile(late, LATE_QS))

    @property
    def late_spread(self) -> tuple[float, float]:
        """(p5, p95) of the lateness about late_s."""
        return self.late_q[LATE_QS.index(0.05)], self.late_q[LATE_QS.index(0.95)]

    def _t(self, mono: float) -> float:
        """An uplink time (monotonic) as the session time the loop takes it."""
        return mono + self._offset + self.late_s

    def _shown_until(self) -> float:
        return float(self._path[-1][-1, 0]) if self._path else -math.inf

    def _check(self, row: np.ndarray) -> None:
        """The confirmed state against the phantom shown for its onboard time."""
        if self.checking:
            self.accuracy.check(row, self._path)

    @property
    def error(self) -> dict[str, Any] | None:
        return self.accuracy.figures()


def _fits(spent: deque[tuple[float, float]], cost: float, share: float, now: float) -> bool:
    """Whether a run of `cost` CPU s keeps the runs `spent` ((when, CPU s), oldest first:
    those older than the window are let go) within `share` of a core over the window."""
    while spent and spent[0][0] <= now - CPU_WINDOW_S:
        spent.popleft()
    return sum(cpu for _, cpu in spent) + cost <= share * CPU_WINDOW_S


def in_process(
    model_path: Path, dt: float, config: ControlConfig, members: int = 0
) -> tuple[Phantom, list[float]]:
    """A Phantom whose twin and band run in this process (made when first asked) on a
    clock the caller sets, `clock[0]` in session seconds: the ground of the headless
    tools (the delay task, the scripted operators), where ground and onboard share one
    clock."""
    made: list[Predictor] = []
    clock = [0.0]

    def ask(kind: str, *args: Any) -> Any:
        if not made:
            made.append(Predictor(model_path, dt, config.model_dump(mode="json"), members))
        got = made[0].ask(kind, *args)
        # (no CPU cap here: a headless tool's re-syncs keep their cadence on its clock,
        # so its figures do not depend on the machine it ran on)
        if kind == "run":
            return got[0], 0.0, 0.0
        return (0.0, got[1]) if kind == "member" else got

    phantom = Phantom(ask, lambda: config.input, clock=lambda: clock[0], members=members)
    return phantom, clock
