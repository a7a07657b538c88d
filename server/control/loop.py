"""The fixed-rate control loop, run in its own process (SPEC §6).

read → controllers → limits → write, every period, sleeping to absolute
deadlines (sleep until shortly before the deadline, then spin: time.sleep alone
overshoots by ~80 µs here).  Every tick is timed; a tick that ends after the next
deadline is an overrun.

Safety lives here, not in the browser: deadman (in the gamepad mapping), input
staleness (no fresh input for `staleness_ms` → zero command, reported), e-stop
within one tick until a deliberate reset, limits.  If the server stops beating
(or this process is orphaned) the arms are stopped and the loop exits.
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
from pydantic import BaseModel, ConfigDict, Field

from server.control.controller import ControlConfig, Controller
from server.control.exchange import (
    CT_ESTOP,
    CT_HEARTBEAT,
    CT_RESET,
    CT_SHUTDOWN,
    IN_AXES,
    IN_BUTTONS,
    IN_CONNECTED,
    IN_SEQ,
    IN_T_RECV,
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
from server.control.gamepad import NEUTRAL, map_input
from server.control.tick import state_row
from server.errors import TrepError
from server.plant.base import DIAG_FIELDS
from server.plant.calibration import DEFAULT_CALIBRATION
from server.plant.factory import make_plant
from server.plant.sim import SimConfig
from server.realtime import lock_memory, realtime_priority
from server.signals import LOG_COLUMNS, N_AXES, N_BUTTONS

log = logging.getLogger(__name__)

SPIN_NS = 60_000  # wake this early, then spin (SCHED_FIFO wakes within ~20 µs)
CATCH_UP = 20  # periods of backlog the loop runs back to back before re-anchoring
S = {name: i for i, name in enumerate(STATUS_FIELDS)}
DQ_CMD = slice(LOG_COLUMNS.index("dq_cmd_u1"), LOG_COLUMNS.index("dq_cmd_l2") + 1)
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
        return _loop(ex, params, stop)
    except TrepError as exc:  # a plant that cannot start: say what to do, no traceback
        log.error("cannot start the %s plant: %s", params.plant, exc)
        return 1
    finally:
        ex.close()


def _loop(ex: Exchange, params: LoopParams, stop: dict[str, int]) -> int:
    plant = make_plant(params.plant, params.sim, params.io, params.calibration)
    plant.configure()
    dt = plant.control_dt
    period = round(dt * 1e9)
    cfg = ControlConfig.model_validate(params.control)
    icfg = cfg.input
    ctrl = Controller(cfg, dt)
    modes_version = ex.modes_version()
    stale_ns = round(params.staleness_ms * 1e6)
    timeout_ns = round(params.server_timeout_s * 1e9)
    stats = _Stats(max(round(1.0 / dt), 10))
    status = np.zeros(ST_SIZE - ST_STATUS)
    status[S["pid"]] = os.getpid()
    last_input_seq = -1.0
    cmd = NEUTRAL
    t_recv = 0.0
    estop_seen = reset_seen = None
    armed = connected = False
    raw_axes, raw_buttons = [0.0] * N_AXES, [0.0] * N_BUTTONS
    ex.ring_prefault()
    ex.ring_reset()
    overruns = 0
    tick = 0
    p99 = (0.0, 0.0)
    stats.p99()  # numpy's first percentile call initialises lazily: not inside the loop
    # The per-tick garbage is tuples freed by reference counting; the cyclic
    # collector would only add multi-millisecond pauses.  Freeze what setup made.
    gc.collect()
    gc.freeze()
    gc.disable()
    # Everything is loaded and allocated: pin it in RAM so no page fault lands in a tick,
    # and only now take real-time priority (set-up at RT priority would starve others).
    log.info("scheduling: %s; %s", realtime_priority(10), lock_memory())
    plant.activate()  # last: a hardware box's watchdog starts counting from here
    started = time.monotonic_ns()
    hz_t0, hz_n, hz = started, 0, 0.0  # the rate is counted from the first timed tick
    deadline = started + period
    log.info("running at %.0f Hz on the %s plant (pid %d)", 1.0 / dt, params.plant, os.getpid())
    try:
        while stop["reason"] == STOP_NONE:
            # Sleep to the absolute deadline.
            now = time.monotonic_ns()
            if deadline - now > SPIN_NS:
                time.sleep((deadline - now - SPIN_NS) / 1e9)
            while time.monotonic_ns() < deadline:
                pass
            t_start = time.monotonic_ns()
            late = t_start - deadline

            # Requests and liveness, from the server.
            ctl = ex.control.read()
            if ctl is not None:
                if estop_seen is None:
                    estop_seen, reset_seen = ctl[CT_ESTOP], ctl[CT_RESET]
                if ctl[CT_ESTOP] != estop_seen:
                    estop_seen = ctl[CT_ESTOP]
                    ctrl.estop = True
                if ctl[CT_RESET] != reset_seen:
                    reset_seen = ctl[CT_RESET]
                    ctrl.reset()
                    plant.deactivate()
                    plant.activate()  # the sim goes back to its initial state
                    armed = False
                if ctl[CT_SHUTDOWN]:
                    stop["reason"] = STOP_REQUESTED
                hb = ctl[CT_HEARTBEAT]
                if hb and t_start - hb > timeout_ns:
                    stop["reason"] = STOP_SERVER_LOST
            if tick % 100 == 0 and params.parent_pid and os.getppid() != params.parent_pid:
                stop["reason"] = STOP_SERVER_LOST
            if stop["reason"] != STOP_NONE:
                break

            # Mode changes (validated by the server; validated again here).
            if ex.modes_version() != modes_version:
                got = ex.read_modes()
                if got is not None:
                    modes_version, doc = got
                    try:
                        new_cfg = ControlConfig.model_validate(doc)
                    except ValueError as exc:
                        log.error("ignoring invalid modes v%d: %s", modes_version, exc)
                    else:
                        prev, estop = ctrl.shaper.prev, ctrl.estop
                        ctrl = Controller(new_cfg, dt)
                        ctrl.shaper.prev, ctrl.estop = prev, estop  # no jump, e-stop stays
                        icfg = new_cfg.input
                        cmd = NEUTRAL
                        last_input_seq = -1.0

            # Operator input: newest wins; too old means zero.
            inp = ex.input.read()
            if inp is not None and inp[IN_SEQ] != last_input_seq:
                last_input_seq = inp[IN_SEQ]
                t_recv = inp[IN_T_RECV]
                connected = bool(inp[IN_CONNECTED])
                raw_axes = inp[IN_AXES : IN_AXES + N_AXES].tolist()
                raw_buttons = inp[IN_BUTTONS : IN_BUTTONS + N_BUTTONS].tolist()
                cmd = map_input(icfg, raw_axes, raw_buttons) if inp[IN_CONNECTED] else NEUTRAL
                if inp[IN_CONNECTED] and not cmd.deadman:
                    armed = True  # an operator input with the deadman let go
                status[S["input_age_ms"]] = (t_start - t_recv) / 1e6
            stale = t_start - t_recv > stale_ns
            if stale or not connected:
                # The operator is gone (stale input, page closed, pad lost): zero at
                # once (SPEC §5), unlike a deadman release, which ramps at the limit.
                ctrl.shaper.stop()
            # After a start or a reset the deadman must be let go once: a held stick
            # never makes the arm lurch the moment the stop is lifted.
            use = NEUTRAL._replace(estop=cmd.estop) if stale or not armed else cmd

            r = plant.read()
            diag = plant.diagnostics()
            if diag[0] and not ctrl.estop:
                # A plant fault (I/O box silent, its watchdog, a driver fault) stops the
                # arms within this tick, and like an e-stop holds until an operator reset.
                ctrl.estop = True
                log.error("plant fault %d: arms stopped; reset once the plant answers", diag[0])
            out = ctrl.step(r.q, r.dq, r.defl, use)
            plant.write(out.dq)
            t_end = time.monotonic_ns()

            tick += 1
            hz_n += 1
            if t_end - hz_t0 >= 1_000_000_000:
                hz = hz_n * 1e9 / (t_end - hz_t0)
                hz_t0, hz_n = t_end, 0
                p99 = stats.p99()
            tick_us = (t_end - t_start) / 1e3
            stats.add(tick_us, late / 1e3)
            if t_end > deadline + period:
                overruns += 1
            status[S["loop_tick"]], status[S["loop_hz"]], status[S["overruns"]] = tick, hz, overruns
            status[S["tick_p99_us"]], status[S["jitter_p99_us"]] = p99
            status[S["input_seq"]], status[S["stale"]] = last_input_seq, stale
            status[S["modes_version"]], status[S["heartbeat_ns"]] = modes_version, t_end
            status[S["armed"]] = armed
            status[DIAG] = diag
            row = state_row(r.t, r, out, use)
            ex.state.write((*row, *status))
            ex.ring_push(
                tick - 1,
                (
                    *row,
                    last_input_seq,
                    stale,
                    armed,
                    connected,
                    *raw_axes,
                    *raw_buttons,
                ),
            )

            deadline += period
            # Late ticks are caught up (the rate stays exact); only when far behind
            # (a stall) re-anchor rather than burst through the backlog.
            if t_end > deadline + CATCH_UP * period:
                deadline = t_end + period
    except Exception:
        log.exception("control loop failed")
        stop["reason"] = STOP_ERROR
    finally:
        plant.deactivate()  # zeroes the joint commands
        plant.close()
        status[S["stopped_reason"]] = stop["reason"]
        status[S["heartbeat_ns"]] = time.monotonic_ns()
        final = ex.state.read()
        if final is not None:
            final[ST_STATUS:] = status
            final[DQ_CMD] = 0.0  # what the plant was told last
            ex.state.write(final)
        log.info(
            "stopped (%s): arms commanded to zero after %d ticks, %d overruns",
            STOP_NAMES.get(stop["reason"], "?"),
            tick,
            overruns,
        )
    return 0 if stop["reason"] in (STOP_SIGNAL, STOP_REQUESTED) else 1
