"""The server's side of the control process: start, watch, restart, stop it, and
hand it input and modes through the shared-memory exchange (never blocking)."""

from __future__ import annotations

import logging
import multiprocessing as mp
import os
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from server.control.config import POSTURES, Posture
from server.control.controller import ControlConfig
from server.control.exchange import (
    CT_ESTOP,
    CT_SHUTDOWN,
    IN_AXES,
    IN_BUTTONS,
    IN_CONNECTED,
    IN_SEQ,
    IN_SIZE,
    IN_T_BROWSER,
    IN_T_RECV,
    ST_PRE,
    ST_STATUS,
    STATUS_FIELDS,
    STOP_NAMES,
    Exchange,
)
from server.control.loop import LoopParams, run_loop
from server.plant.sim import model_links
from server.signals import N_AXES, N_BUTTONS, log_columns

log = logging.getLogger(__name__)

HEARTBEAT_S = 0.1
ALIVE_WITHIN_NS = 500_000_000  # a loop whose last tick is older than this is not running


class ControlSupervisor:
    def __init__(self, params: LoopParams, config: ControlConfig) -> None:
        self.params = params
        self.config = config
        self.links_u = model_links(params.sim.model_path)
        self.columns = log_columns(self.links_u)  # the model's, as telemetry gives them
        self.ex = Exchange.create()
        self._last_snap: dict[str, Any] | None = None
        self._ctx = mp.get_context("spawn")  # a clean interpreter, no server state forked
        self._proc: mp.process.BaseProcess | None = None
        self._beating = threading.Event()
        self._beat_thread: threading.Thread | None = None
        self._seq = 0.0
        self.starts = 0
        # Called just before a control session starts / after it has stopped (the
        # recorder opens and closes its recording there).
        self.on_start: list[Callable[[], None]] = []
        self.on_stop: list[Callable[[str], None]] = []

    # -- lifecycle --------------------------------------------------------------------

    def start(self) -> None:
        self.ex.control.write_at(CT_SHUTDOWN, 0.0)
        self.ex.publish_modes(self.config.model_dump(mode="json"))
        self.ex.beat()
        self.ex.ring_reset()  # the new session's ticks start at 0
        for hook in self.on_start:
            hook()
        params = self.params.model_copy(
            update={"control": self.config.model_dump(mode="json"), "parent_pid": os.getpid()}
        )
        self._proc = self._ctx.Process(
            target=run_loop, args=(self.ex.names, params), name="trep-control", daemon=True
        )
        self._proc.start()
        self.starts += 1
        if self._beat_thread is None:
            self._beating.set()
            self._beat_thread = threading.Thread(
                target=self._beat, name="trep-heartbeat", daemon=True
            )
            self._beat_thread.start()
        log.info("control process started (pid %s)", self._proc.pid)

    def wait_running(self, timeout: float = 20.0) -> bool:
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end:
            if self.running():
                return True
            if self._proc is not None and not self._proc.is_alive():
                return False
            time.sleep(0.02)
        return False

    def stop(self, timeout: float = 3.0, reason: str = "stopped by the server") -> None:
        if self._proc is None:
            return
        self.ex.control.write_at(CT_SHUTDOWN, 1.0)
        self._proc.join(timeout)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(1.0)
        self._proc = None
        for hook in self.on_stop:
            hook(reason)

    def restart(self) -> None:
        self.stop(reason="control process restarted")
        self.start()

    def close(self) -> None:
        self.stop()
        self._beating.clear()
        self.ex.close()

    def _beat(self) -> None:
        while self._beating.is_set():
            self.ex.beat()
            time.sleep(HEARTBEAT_S)

    # -- status -----------------------------------------------------------------------

    @property
    def pid(self) -> int | None:
        return self._proc.pid if self._proc is not None else None

    def process_alive(self) -> bool:
        return self._proc is not None and self._proc.is_alive()

    def running(self) -> bool:
        """The process is alive and ticked within the last half second."""
        st = self.ex.state.read()
        if st is None or not self.process_alive():
            return False
        # The state must be this process's: just after a restart the block still holds
        # the last ticks of the one before, with a heartbeat that looks fresh.
        if self._proc is None or int(st[ST_STATUS + STATUS_FIELDS.index("pid")]) != self._proc.pid:
            return False
        hb = st[ST_STATUS + STATUS_FIELDS.index("heartbeat_ns")]
        return bool(time.monotonic_ns() - hb < ALIVE_WITHIN_NS) and self.stopped_reason(st) == 0

    @staticmethod
    def stopped_reason(st: np.ndarray) -> int:
        return int(st[ST_STATUS + STATUS_FIELDS.index("stopped_reason")])

    def snapshot(self) -> dict[str, Any] | None:
        """Latest state by §8.2 name, plus loop status; None before the first tick.
        `row` and `pre` (arrays) are for the ground's twin: the whole row, and the
        controllers' and sensors' state just before its tick (ground/predict.py)."""
        st = self.ex.state.read()
        if st is None:  # the loop kept the block busy (a write preempted): the last read
            return self._last_snap
        if st[ST_STATUS + STATUS_FIELDS.index("loop_tick")] == 0:
            self._last_snap = None
            return None
        cols = self.columns
        state = dict(zip(cols, st[: len(cols)].tolist(), strict=True))  # (the first of ROW_COLUMNS)
        status = dict(zip(STATUS_FIELDS, st[ST_STATUS:ST_PRE].tolist(), strict=True))
        status["running"] = self.running()
        status["stopped"] = STOP_NAMES.get(int(status["stopped_reason"]), "?")
        self._last_snap = {
            "state": state,
            "status": status,
            "row": st[:ST_STATUS],
            "pre": st[ST_PRE:],
        }
        return self._last_snap

    # -- commands to the loop ---------------------------------------------------------

    def send_input(self, seq: int, t_browser: float, axes, buttons, connected: bool) -> None:
        v = np.zeros(IN_SIZE)
        v[IN_SEQ] = seq
        v[IN_T_RECV] = time.monotonic_ns()
        v[IN_T_BROWSER] = t_browser
        v[IN_CONNECTED] = 1.0 if connected else 0.0
        v[IN_AXES : IN_AXES + N_AXES] = axes
        v[IN_BUTTONS : IN_BUTTONS + len(buttons)] = buttons
        self.ex.input.write(v)

    def send_plan(self, block: np.ndarray) -> None:
        """A committed plan (control/plan.py `pack`), or its cancel, to the loop."""
        self.ex.plan.write(block)

    def release_input(self) -> None:
        """The driving page went away: neutral input, at once (not after staleness)."""
        self._seq += 1
        self.send_input(-int(self._seq), 0.0, [0.0] * N_AXES, [0.0] * N_BUTTONS, connected=False)

    def set_config(self, config: ControlConfig) -> int:
        self.config = config
        return self.ex.publish_modes(config.model_dump(mode="json"))

    def modes_verdict(self, version: int) -> tuple[bool, str] | None:
        """(applied, the loop's reason if refused) for a mode set, once the running loop
        has seen it; None before then."""
        st = self.ex.state.read()
        if st is None:
            return None
        if int(st[ST_STATUS + STATUS_FIELDS.index("modes_rejected")]) == version:
            return False, self.ex.read_reply()
        if int(st[ST_STATUS + STATUS_FIELDS.index("modes_version")]) >= version:
            return True, ""
        return None

    def estop(self) -> None:
        self.ex.request(CT_ESTOP)

    def reset(self, posture: Posture = "home") -> None:
        self.ex.request_reset(POSTURES.index(posture))

    def disturb(self, dx_b: float) -> None:
        """A kick of the base (sim plant): its velocity steps by dx_b m/s."""
        self.ex.request_disturb(dx_b)
