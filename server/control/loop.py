"""The fixed-rate control loop, run in its own process (SPEC §6).

read → controllers → limits → write, every period, sleeping to absolute
deadlines (sleep until shortly before the deadline, then spin: time.sleep alone
overshoots by ~80 µs here).  Every tick is timed; a tick that ends after the next
deadline is an overrun.

Safety lives here, not in the browser: deadman (in the gamepad mapping), input
staleness (no fresh input for `staleness_ms` → zero command, reported), e-stop
within one tick until a deliberate reset, limits.  If the server stops beating
for `server_timeout_s` the arms are stopped and the loop waits, disarmed, for it
(a slow server on a busy machine is not a dead one: its operator input is stale
long before, so the arms stopped already); if this process is orphaned (the server
is gone, checked every 0.1 s) the arms are stopped and the loop exits.
"""

from __future__ import annotations

import gc
import logging
import os
import signal
import time
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from server.control.config import N_STATE, POSTURES
from server.control.controller import ControlConfig, Controller
from server.control.exchange import (
    CT_DISTURB,
    CT_DISTURB_V,
    CT_ESTOP,
    CT_HEARTBEAT,
    CT_POSTURE,
    CT_RESET,
    CT_SHUTDOWN,
    EV_DISTURB,
    EV_ESTOP,
    EV_READY,
    EV_RESET,
    HIST_BINS,
    HIST_LATE,
    HIST_TICK,
    HIST_WORK,
    IN_AXES,
    IN_BUTTONS,
    IN_CONNECTED,
    IN_SEQ,
    IN_T_RECV,
    RING_ROW,
    ST_PRE,
    ST_SIZE,
    ST_STATUS,
    STATUS_FIELDS,
    STOP_ERROR,
    STOP_NAMES,
    STOP_NONE,
    STOP_REQUESTED,
    STOP_SERVER_LOST,
    STOP_SIGNAL,
    Exchange,
    ExchangeNames,
)
from server.control.gamepad import NEUTRAL, Arbiter, OperatorCommand, map_input
from server.control.modelcheck import analytic_model
from server.control.plan import OnboardPlan
from server.control.tick import N_COLUMNS, tick, warm_tick, warm_up
from server.errors import TrepError, problems
from server.plant.base import DIAG_FIELDS
from server.plant.beat import correction_ns
from server.plant.calibration import DEFAULT_CALIBRATION
from server.plant.factory import make_plant
from server.plant.sim import SimConfig, load_model
from server.realtime import lock_memory, realtime_priority
from server.signals import N_AXES, N_BUTTONS, ROW_COLUMNS

log = logging.getLogger(__name__)

SPIN_NS = 60_000  # wake this early, then spin (SCHED_FIFO wakes within ~20 µs)
# Woken from a 1 ms sleep, a tick finds its code and data gone from the caches (the
# host's other tenants share this core): 8.7 µs back to back, 112 µs median after a
# sleep, measured.  So the loop wakes this much earlier and runs a throwaway tick on
# the plant's scratch twin first (tick.warm_tick), which brings the working set back.
WARM_NS = 250_000
CATCH_UP = 20  # periods of backlog the loop runs back to back before re-anchoring
S = {name: i for i, name in enumerate(STATUS_FIELDS)}
DQ_CMD = [ROW_COLUMNS.index(f"dq_cmd_{j}") for j in ("u1", "u2", "u3", "l1", "l2")]
DIAG = slice(S[DIAG_FIELDS[0]], S[DIAG_FIELDS[-1]] + 1)


class LoopParams(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    plant: str = "sim"
    sim: SimConfig = Field(default_factory=SimConfig)
    io: str | None = None  # HOST:PORT of the I/O box (hardware plant)
    calibration: Path = DEFAULT_CALIBRATION
    control: dict[str, Any] = Field(default_factory=dict)  # ControlConfig as JSON
    staleness_ms: float = 100.0
    server_timeout_s: float = 1.0
    parent_pid: int = 0


class _Stats:
    """Tick durations and start lateness over the last second."""

    def __init__(self, n: int) -> None:
        self.tick = np.zeros(n)
        self.late = np.zeros(n)
        self.i = 0
        self.n = n

    def add(self, tick_us: float, late_us: float) -> None:
        self.tick[self.i] = tick_us
        self.late[self.i] = late_us
        self.i = (self.i + 1) % self.n

    def p99(self) -> tuple[float, float]:
        return float(np.percentile(self.tick, 99)), float(np.percentile(self.late, 99))


def run_loop(names: ExchangeNames, params: LoopParams) -> int:
    """Process entry point.  Returns (exits with) 0 on a clean stop."""
    logging.basicConfig(level=logging.INFO, format="%(levelname)s control-loop: %(message)s")
    stop = {"reason": STOP_NONE}

    def on_signal(signum, frame) -> None:
        stop["reason"] = STOP_SIGNAL

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    ex = Exchange.attach(names)
    try:
        return _Loop(ex, params, stop).run()
    except TrepError as exc:  # a plant that cannot start: say what to do, no traceback
        log.error("cannot start the %s plant: %s", params.plant, exc)
        return 1
    finally:
        ex.close()


class _Loop:
    """What the loop keeps between periods; each method is one concern of a period:
    the server's requests, mode changes, operator input, the tick, the figures."""

    def __init__(self, ex: Exchange, params: LoopParams, stop: dict[str, int]) -> None:
        self.ex, self.params, self.stop = ex, params, stop
        # The compiled tick, loaded now: not in the first real-time tick.
        warm_up()
        self.plant = make_plant(params.plant, params.sim, params.io, params.calibration)
        self.plant.configure()
        self.dt = self.plant.control_dt
        self.period = round(self.dt * 1e9)
        cfg = ControlConfig.model_validate(params.control)
        self.icfg = cfg.input
        self.modes_version = self.modes_seen = ex.modes_version()
        self.stale_ns = round(params.staleness_ms * 1e6)
        self.timeout_ns = round(params.server_timeout_s * 1e9)
        self.stats = _Stats(max(round(1.0 / self.dt), 10))
        self.status = np.zeros(ST_PRE - ST_STATUS)
        self.status[S["pid"]] = os.getpid()
        self.last_input_seq = -1.0
        self.cmd = NEUTRAL
        self.t_recv = 0.0
        self.estop_seen: float | None = None
        self.event = 0  # the requests this tick applied (EV_* bits), for the recording
        self.reset_seen: float | None = None
        self.disturb_seen: float | None = None
        self.arb = Arbiter()  # whether the operator's command is acted on
        self.connected = False
        self.server_stalled = False  # no heartbeat for server_timeout_s: arms held stopped
        self.raw_axes, self.raw_buttons = [0.0] * N_AXES, [0.0] * N_BUTTONS
        # Preallocated: the tick fills the row; the state block and the ring get copies.
        self.row = np.zeros(N_COLUMNS)
        self.out = np.zeros(ST_SIZE)
        self.ring_row = np.zeros(RING_ROW)
        self.overruns = 0
        self.ticks = 0
        self.p99 = (0.0, 0.0)
        self.hz = 0.0
        self.hz_t0 = self.hz_n = self.deadline = 0  # set as the loop starts
        # The controllers' model of the arms, from the model file (the hardware plant's
        # arms are the default file's: a 3-link file is refused for it, plant/factory.py).
        self.model = analytic_model(load_model(params.sim.model_path))
        self.ctrl = Controller(cfg, self.dt, self.model)
        self.scratch_ctrl = Controller(cfg, self.dt, self.model)
        self.scratch_row = np.zeros(N_COLUMNS)
        self.plan = OnboardPlan()
        self.plan_seen = ex.plan.version

    # -- one period's concerns -----------------------------------------------------------

    def requests(self, now: int) -> None:
        """E-stop, reset and shutdown requests, and the server's heartbeat."""
        ctl = self.ex.control.read()
        self.event = 0
        if ctl is not None:
            if self.estop_seen is None:
                self.estop_seen, self.reset_seen = ctl[CT_ESTOP], ctl[CT_RESET]
                self.disturb_seen = ctl[CT_DISTURB]
            if ctl[CT_ESTOP] != self.estop_seen:
                self.estop_seen = ctl[CT_ESTOP]
                self.ctrl.request_estop()
                self.plan.estop()
                self.event |= EV_ESTOP
            if ctl[CT_RESET] != self.reset_seen:
                self.reset_seen = ctl[CT_RESET]
                self.plant.clear_faults()
                ready = ctl[CT_POSTURE] == POSTURES.index("ready")
                self.ctrl.request_home(ready)  # through the ticks, at limited speed (§10)
                self.plan.cancel()
                self.arb.disarm()
                self.event |= EV_RESET | (EV_READY if ready else 0)
            if ctl[CT_DISTURB] != self.disturb_seen:
                self.disturb_seen = ctl[CT_DISTURB]
                try:
                    self.plant.disturb(float(ctl[CT_DISTURB_V]))
                    self.event |= EV_DISTURB
                except TrepError as exc:  # (the server refuses it first: a hardware plant)
                    log.error("disturbance refused: %s", exc)
            if ctl[CT_SHUTDOWN]:
                self.stop["reason"] = STOP_REQUESTED
            hb = ctl[CT_HEARTBEAT]
            stalled = bool(hb) and now - hb > self.timeout_ns
            if stalled and not self.server_stalled:
                log.warning(
                    "no heartbeat from the server for %.1f s: arms stopped until "
                    "it beats again and the deadman is let go once",
                    (now - hb) / 1e9,
                )
                self.status[S["server_stalls"]] += 1
            elif self.server_stalled and not stalled:
                log.info("the server beats again")
            self.server_stalled = stalled
        if self.ex.plan.version != self.plan_seen:  # a plan committed (or cancelled)
            block = self.ex.plan.read()
            if block is not None:
                self.plan_seen = self.ex.plan.version
                self.plan.load(block, self.ticks * self.dt)
        parent = self.params.parent_pid
        if self.ticks % 100 == 0 and parent and os.getppid() != parent:
            self.stop["reason"] = STOP_SERVER_LOST

    def modes(self) -> None:
        """A new mode document (validated by the server; validated again here)."""
        if self.ex.modes_version() == self.modes_seen:
            return
        got = self.ex.read_modes()
        if got is None:
            return
        version, doc = got
        self.modes_seen = version  # applied or refused below
        try:
            cfg = ControlConfig.model_validate(doc)
            self.ctrl.reconfigure(cfg)  # no jump, e-stop stays
        except (ValueError, TrepError) as exc:
            why = problems(exc, whole="modes") if isinstance(exc, ValidationError) else str(exc)
            log.error("refused modes v%d: %s", version, why)
            self.ex.write_reply(why)
            self.status[S["modes_rejected"]] = version
            return
        self.modes_version = version
        self.icfg = cfg.input
        self.cmd = NEUTRAL
        self.last_input_seq = -1.0

    def operator(self, now: int) -> tuple[OperatorCommand, bool, bool]:
        """The command the controllers act on, whether the input is stale, and whether
        the operator is gone (halt).  Newest input wins; too old means zero."""
        inp = self.ex.input.read()
        planned = self.plan.frame(self.ticks * self.dt)
        if planned is not None:  # a committed plan drives (its own frames, recorded)
            if inp is not None:
                self.last_input_seq, self.t_recv = inp[IN_SEQ], now  # (fresh after it)
            self.raw_axes, self.raw_buttons = planned
            self.connected = True  # (as the recording must say, for a replay)
            self.arb.plan_frame()
            return map_input(self.icfg, *planned), False, False
        if self.arb.operator_frame():  # a plan ended (done, aborted): its command let go
            self.cmd = NEUTRAL
            # (the recording holds what is applied from here: the stick let go)
            self.raw_axes, self.raw_buttons = [0.0] * N_AXES, [0.0] * N_BUTTONS
        # (an input slot never written holds zeros: not an operator letting go)
        if inp is not None and inp[IN_SEQ] != self.last_input_seq and inp[IN_T_RECV] > 0:
            self.last_input_seq = inp[IN_SEQ]
            self.t_recv = inp[IN_T_RECV]
            self.connected = bool(inp[IN_CONNECTED])
            self.raw_axes = inp[IN_AXES : IN_AXES + N_AXES].tolist()
            self.raw_buttons = inp[IN_BUTTONS : IN_BUTTONS + N_BUTTONS].tolist()
            pad = map_input(self.icfg, self.raw_axes, self.raw_buttons)
            self.cmd = pad if self.connected else NEUTRAL
            self.arb.landed(pad.deadman)
            self.status[S["input_age_ms"]] = (now - self.t_recv) / 1e6
        stale = now - self.t_recv > self.stale_ns
        # After a start or a reset the deadman must be let go once: a held stick
        # never makes the arm lurch the moment the stop is lifted.
        if self.server_stalled:
            self.arb.disarm()
        use = self.cmd if self.arb.acts(stale) else NEUTRAL._replace(estop=self.cmd.estop)
        return use, stale, stale or not self.connected or self.server_stalled

    def before_tick(self) -> None:
        """What the ground's twin starts from, beside the row this tick makes: the
        controllers' state and the sensor filters' as they are before it."""
        pre = self.out[ST_PRE:]
        pre[:N_STATE] = self.ctrl.s
        self.plant.sensor_state_into(pre[N_STATE:])

    def publish(self, row: np.ndarray, stale: bool, t_start: int, t_tick: int, t_end: int) -> None:
        """The tick's figures and row to the server; the row and the input the loop
        applied to the recording ring."""
        self.ticks += 1
        self.hz_n += 1
        if t_end - self.hz_t0 >= 1_000_000_000:
            self.hz = self.hz_n * 1e9 / (t_end - self.hz_t0)
            self.hz_t0, self.hz_n = t_end, 0
            self.p99 = self.stats.p99()
        tick_us, late_us = (t_end - t_tick) / 1e3, (t_start - self.deadline) / 1e3
        self.stats.add(tick_us, late_us)
        hist = self.ex.hist
        hist[HIST_TICK, min(int(tick_us), HIST_BINS - 1)] += 1.0
        hist[HIST_LATE, min(max(int(late_us), 0), HIST_BINS - 1)] += 1.0
        hist[HIST_WORK, min(int((t_end - t_start) / 1e3), HIST_BINS - 1)] += 1.0
        if t_end > self.deadline + self.period:
            self.overruns += 1
        st = self.status
        st[S["loop_tick"]], st[S["loop_hz"]], st[S["overruns"]] = self.ticks, self.hz, self.overruns
        st[S["tick_p99_us"]], st[S["jitter_p99_us"]] = self.p99
        st[S["input_seq"]], st[S["stale"]] = self.last_input_seq, stale
        st[S["modes_version"]], st[S["heartbeat_ns"]] = self.modes_version, t_end
        st[S["armed"]] = self.arb.armed
        st[S["home_progress"]] = self.ctrl.home_progress() if self.ctrl.homing else -1.0
        self.plan.check(row)
        p = self.plan
        st[S["plan_state"]], st[S["plan_reason"]] = p.state, p.reason
        st[S["plan_dev_mm"]], st[S["plan_version"]] = p.dev_mm, p.version
        st[S["plan_dev_max_mm"]] = p.dev_max_mm
        st[DIAG] = self.plant.diagnostics()
        out, ring = self.out, self.ring_row
        out[:N_COLUMNS], out[ST_STATUS:ST_PRE] = row, st  # (out[ST_PRE:]: before the tick)
        self.ex.state.write(out)
        ring[:N_COLUMNS] = row
        ring[N_COLUMNS:] = (
            self.last_input_seq,
            stale,
            self.arb.armed,
            self.connected,
            *self.raw_axes,
            *self.raw_buttons,
            self.event,
            self.modes_version,
            self.plant.io_cmd_lag,
        )
        self.ex.ring_push(self.ticks - 1, ring)

    # -- the loop --------------------------------------------------------------------------

    def run(self) -> int:
        ex, period = self.ex, self.period
        ex.ring_prefault()
        ex.ring_reset()
        self.stats.p99()  # numpy's first percentile call initialises lazily: not in a tick
        # The per-tick garbage is tuples freed by reference counting; the cyclic
        # collector would only add multi-millisecond pauses.  Freeze what setup made.
        gc.collect()
        gc.freeze()
        gc.disable()
        # Everything is loaded and allocated: pin it in RAM so no page fault lands in a
        # tick, and only now take real-time priority (set-up at RT priority starves others).
        log.info("scheduling: %s; %s", realtime_priority(10), lock_memory())
        self.plant.activate()  # last: a hardware box's watchdog starts counting from here
        started = time.monotonic_ns()
        self.hz_t0, self.hz_n = started, 0  # the rate is counted from the first timed tick
        self.deadline = started + period
        log.info(
            "running at %.0f Hz on the %s plant (pid %d)",
            1.0 / self.dt,
            self.params.plant,
            os.getpid(),
        )
        try:
            while self.stop["reason"] == STOP_NONE:
                self._sleep_to(self.deadline)
                t_start = time.monotonic_ns()
                self.requests(t_start)
                if self.stop["reason"] != STOP_NONE:
                    break
                self.modes()
                use, stale, halt = self.operator(t_start)
                self.before_tick()
                t_tick = time.monotonic_ns()
                tick(self.plant, self.ctrl, use, self.ticks * self.dt, halt, self.row)
                t_end = time.monotonic_ns()
                self.publish(self.row, stale, t_start, t_tick, t_end)
                # (a plant with a clock of its own, the I/O box, sets the phase)
                self.deadline += period + correction_ns(self.plant.beat_error_ns(t_start))
                # Late ticks are caught up (the rate stays exact); only when far behind
                # (a stall) re-anchor rather than burst through the backlog.
                if t_end > self.deadline + CATCH_UP * period:
                    self.deadline = t_end + period
        except Exception:
            log.exception("control loop failed")
            self.stop["reason"] = STOP_ERROR
        finally:
            self.finish()
        return 0 if self.stop["reason"] in (STOP_SIGNAL, STOP_REQUESTED) else 1

    def _sleep_to(self, deadline: int) -> None:
        """Sleep to the absolute deadline: short of it, warm the caches with a throwaway
        tick, then spin the rest."""
        now = time.monotonic_ns()
        if deadline - now > WARM_NS:
            time.sleep((deadline - now - WARM_NS) / 1e9)
            self._warm()
        now = time.monotonic_ns()
        if deadline - now > SPIN_NS:
            time.sleep((deadline - now - SPIN_NS) / 1e9)
        while time.monotonic_ns() < deadline:
            pass

    def _warm(self) -> None:
        self.ex.control.read()  # the period's reads, warmed too (their values unused)
        self.ex.input.read()
        warm_tick(self.plant, self.scratch_ctrl, self.cmd, self.scratch_row)

    def finish(self) -> None:
        """Arms commanded to zero, and the server told why the loop stopped."""
        self.plant.deactivate()  # zeroes the joint commands
        self.plant.close()
        self.status[S["stopped_reason"]] = self.stop["reason"]
        self.status[S["heartbeat_ns"]] = time.monotonic_ns()
        final = self.ex.state.read()
        if final is not None:
            final[ST_STATUS:ST_PRE] = self.status
            final[DQ_CMD] = 0.0  # what the plant was told last
            self.ex.state.write(final)
        log.info(
            "stopped (%s): arms commanded to zero after %d ticks, %d overruns",
            STOP_NAMES.get(self.stop["reason"], "?"),
            self.ticks,
            self.overruns,
        )
