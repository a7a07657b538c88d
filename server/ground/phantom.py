"""The phantom's worker process and its thread in the server (SPEC §12).

The twin's ticks run in a process of their own (`Worker`): the compiled call holds
the GIL for milliseconds, and the server must pass the pad on within a few.  The
`PhantomRunner` thread carries the phantom on at 30 Hz (ground/predict.py), and
starts the worker only the first time the link delays anything.
"""

from __future__ import annotations

import json
import logging
import math
import multiprocessing as mp
import os
import threading
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

from server.control.config import ControlConfig
from server.errors import TrepError
from server.ground.ensemble import MEMBERS, WIDE_MM, Predictor, spread_of
from server.ground.predict import CYCLE_S, Phantom
from server.ground.twin import Twin, preview

log = logging.getLogger(__name__)


def _serve(conn: Any, model_path: str, dt: float, config: dict[str, Any], members: int) -> None:
    """The worker: the twin and its ensemble's messages (ground/ensemble.py `Predictor`)
    | ("preview", config, row, pre, times, cmds, halts, n, every) → a plan's path (a twin
    of its own per mode document) | None to end."""
    logging.basicConfig(level=logging.WARNING)
    os.nice(5)  # the server's threads first (the loop is real-time anyway)
    predictor = Predictor(Path(model_path), dt, config, members)
    others: dict[str, Twin] = {}  # a plan previewed under other modes
    conn.send("ready")
    while True:
        try:
            msg = conn.recv()
        except EOFError:
            return
        if msg is None:
            return
        try:
            if msg[0] == "preview":  # (with its band: the members run the plan too)
                doc, (row, pre, times, cmds, halts, n, every, wide_m) = msg[1], msg[2:]
                key = json.dumps(doc, sort_keys=True)
                if key not in others:
                    others[key] = Twin(Path(model_path), dt, doc)
                band_of = predictor.ensemble.preview_band(row, pre, doc, (times, cmds, halts), n)
                conn.send(
                    preview(others[key], row, pre, times, cmds, halts, n, every, band_of, wide_m)
                )
            else:
                conn.send(predictor.ask(*msg))
        except Exception as exc:  # one bad run must not end the phantom
            log.exception("predictor: a run failed")
            conn.send(exc)


def why_wide(tip_mm: float, cfg: ControlConfig, spread: bool, late: tuple[float, float]) -> str:
    """The line the page shows where the band is wide (SPEC §12): what makes it so."""
    by = f"uncertain by ±{tip_mm:.1f} mm"
    if cfg.links_u == 3 and cfg.upper.suppresses():
        return (
            "the posture's self-motion follows the gauge's noise; the tip's reversal at "
            f"det J_e = 0 is {by}"
        )
    if cfg.upper.suppresses() or cfg.lower.suppresses():
        return f"the base's suppression feeds the gauge's noise into the arm: the tip is {by}"
    if spread:
        return f"the fitted model is known within its intervals: the tip is {by}"
    return (
        f"the uplink's inputs land {1e3 * (late[1] - late[0]):.1f} ms apart from when "
        f"they are due: the tip is {by}"
    )


class PredictorError(TrepError):
    """The predictor's worker failed or ended."""


class Worker:
    """The twin in its own process, asked over a pipe (one caller at a time)."""

    def __init__(
        self, model_path: Path, dt: float, config: dict[str, Any], members: int = MEMBERS
    ) -> None:
        ctx = mp.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(
            target=_serve,
            args=(child, str(model_path), dt, config, members),
            name="trep-predictor",
            daemon=True,
        )
        self._lock = threading.Lock()
        self._proc.start()
        child.close()
        if not self._conn.poll(120.0):
            raise PredictorError("the predictor did not start within 120 s")
        self._conn.recv()

    def ask(self, *msg: Any) -> Any:
        try:
            with self._lock:  # (the phantom's thread and a plan's preview)
                self._conn.send(msg)
                got = self._conn.recv()
        except (EOFError, OSError) as exc:
            self._proc.join(1.0)
            raise PredictorError(
                f"the predictor process ended (exit code {self._proc.exitcode}): {exc}"
            ) from exc
        if isinstance(got, Exception):
            raise PredictorError(str(got))
        return got

    def pid(self) -> int | None:
        return self._proc.pid

    def close(self) -> None:
        try:
            self._conn.send(None)
        except (OSError, ValueError):
            pass
        self._proc.join(5.0)
        if self._proc.is_alive():
            self._proc.kill()


def _cpu_s(pid: int | None) -> float | None:
    """A process's CPU time so far (user + system), s; None if it is gone."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError, TypeError):
        return None


class PhantomRunner:
    """The phantom's thread in the server: its worker starts the first time the link
    delays anything (a console in the room pays nothing), and it follows the modes.

    `shown()` gives the snapshot the ground shows now, `up_s()` the uplink's delay
    (None: the link delays nothing), `config()` the modes in force."""

    def __init__(
        self,
        shown: Callable[[], dict[str, Any] | None],
        up_s: Callable[[], float | None],
        config: Callable[[], ControlConfig],
        model_path: Path,
        dt: float,
        stale_s: float | None = None,
        members: int = MEMBERS,
        wide_mm: float = WIDE_MM,
    ) -> None:
        self.shown, self.up_s, self.config = shown, up_s, config
        self.wide_mm = wide_mm  # the band is wide past this: the page says why
        self.model_path, self.dt, self.members = model_path, dt, members
        self._spread = bool(spread_of(model_path))  # (a fit's intervals: its members draw them)
        # each new phantom (the console records it: a video draws what the ground saw)
        self.on_phantom: Callable[[dict[str, Any]], None] | None = None
        self.phantom = Phantom(
            self._ask, lambda: self.config().input, stale_s=stale_s, members=members
        )
        # (the modes before any set is sent: the twin's for every version until one lands)
        self.phantom.note_modes(-math.inf, 0, config().model_dump(mode="json"))
        self.worker: Worker | None = None
        self.error: str | None = None
        self._stop = threading.Event()
        self._start_lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, name="trep-phantom", daemon=True)
        self._cycle_ms: deque[float] = deque(maxlen=300)
        self._cpu0: tuple[float, float] | None = None  # (wall, worker CPU) when it started

    def _ask(self, *msg: Any) -> Any:
        if self.worker is None:
            raise PredictorError("the predictor is not running")
        return self.worker.ask(*msg)

    def new_link(self) -> None:
        self.phantom.new_link()

    def start(self) -> PhantomRunner:
        self._thread.start()
        return self

    def _run(self) -> None:
        next_t = time.monotonic()
        while not self._stop.wait(max(0.0, next_t - time.monotonic())):
            next_t = max(next_t + CYCLE_S, time.monotonic() - CYCLE_S)  # (no burst after a stall)
            t0 = time.perf_counter()
            try:
                self._cycle()
                self.error = None
            except Exception as exc:  # the phantom must never cost the console
                if self.error is None:
                    log.exception("phantom: a cycle failed; it is retried every second")
                self.error = str(exc) or type(exc).__name__
                self.phantom.latest = None
                self.phantom.forget()
                next_t = time.monotonic() + 1.0
            self._cycle_ms.append((time.perf_counter() - t0) * 1e3)

    def _cycle(self) -> None:
        up = self.up_s()
        if up is None:
            self.phantom.latest = None
            return
        self.ensure_worker()
        self.phantom.step(self.shown(), up, self.dt)
        latest = self.phantom.latest
        band = latest.get("band") if latest is not None else None
        if band and (band.get("tip_mm") or 0.0) > self.wide_mm:
            why = why_wide(band["tip_mm"], self.config(), self._spread, self.phantom.late_spread)
            # (replaced whole, not changed in place: telemetry reads it from another thread)
            self.phantom.latest = {**latest, "band": {**band, "why": why}}
        if self.on_phantom is not None and self.phantom.latest is not None:
            self.on_phantom(self.phantom.latest)

    def ensure_worker(self) -> Worker:
        """The worker, started now if it is not yet (from any thread)."""
        with self._start_lock:
            if self.worker is None:
                conf = self.config()
                self.worker = Worker(
                    self.model_path, self.dt, conf.model_dump(mode="json"), self.members
                )
                self._cpu0 = (time.monotonic(), _cpu_s(self.worker.pid()) or 0.0)
                log.info("phantom: predictor started (pid %s)", self.worker.pid())
            return self.worker

    def status(self) -> dict[str, Any]:
        """For /api/health: whether it runs, its rates and what it costs."""
        w = self.worker
        cpu = None
        if w is not None and self._cpu0 is not None:
            now, used = time.monotonic(), _cpu_s(w.pid())
            if used is not None and now > self._cpu0[0]:
                cpu = round((used - self._cpu0[1]) / (now - self._cpu0[0]), 3)
        ms = sorted(self._cycle_ms)
        return {
            "active": self.phantom.latest is not None,
            "pid": w.pid() if w is not None else None,
            "resyncs": self.phantom.resyncs,
            # of which to a state the twin had foretold to the last bit (nothing ran again)
            "resyncs_confirmed": self.phantom.confirmed,
            "resyncs_held": dict(self.phantom.held),  # due, but: no newer state, CPU cap
            "resync_cpu_ms": round(self.phantom.resync_cpu_s * 1e3, 2),  # the last one's
            "cycle_ms_p50": round(ms[len(ms) // 2], 2) if ms else None,
            "cycle_ms_max": round(ms[-1], 2) if ms else None,
            "worker_cpu_share": cpu,  # of one core, since it started (the band's too)
            # how late the uplink delivers, as the phantom takes it (median; p5, p95 about it)
            "uplink_late_ms": round(self.phantom.late_s * 1e3, 2),
            "uplink_late_spread_ms": [round(v * 1e3, 2) for v in self.phantom.late_spread],
            "band_members": self.members,
            "member_resyncs": self.phantom.member_resyncs,
            # the band's ensemble's CPU seconds over the last second
            "ensemble_cpu_share": round(self.phantom.ensemble_share(), 3),
            "error": self.error,
        }

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(5.0)
        if self.worker is not None:
            self.worker.close()
