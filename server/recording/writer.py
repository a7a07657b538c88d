"""The recorder: a server thread that drains the loop's ring into the current recording.

The loop never waits on it: it pushes every tick into a shared-memory ring (16 s
deep) and moves on.  This thread copies what is new every DRAIN_S and appends it
to `ticks.trz` as one compressed frame (recording/frames.py); the operating system
holds what was written, so a `kill -9` of the whole server loses at most the rows
not yet drained (≤ DRAIN_S plus one write).

Disk space (SPEC §7): below `min_free_bytes` free the recording stops cleanly with
an alert, the loop runs on; finished recordings beyond `keep_bytes` in all are
deleted oldest first (never the live one, never one marked keep).
If the thread falls a whole ring behind, the overwritten ticks are counted as lost
and reported (health, meta, an event), never hidden.  A write error (full disk,
unwritable folder) ends the writing of that recording and is reported; the
control loop runs on regardless.
"""

from __future__ import annotations

import json
import logging
import queue
import shutil
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from server.control.exchange import RING_SLOTS, Exchange
from server.recording.frames import FrameWriter
from server.recording.store import TICKS, Meta, RecordingError, RecordingStore

log = logging.getLogger(__name__)

DRAIN_S = 0.1
SPACE_S = 5.0  # how often the space used and free is measured, and retention applied
GB = 1e9


RowsListener = Callable[[str, NDArray[np.float64]], None]


class Recorder:
    """Lifecycle: start() the thread; begin() / end() one recording per control
    session, split() it into the next while the session runs; event() from any
    thread; close() at shutdown.  `listeners` see every block of rows as it is
    written, with its recording's id: exactly the rows the recording holds."""

    def __init__(
        self,
        store: RecordingStore,
        ex: Exchange,
        control_dt: float,
        loop_alive: Callable[[], bool],
        keep_bytes: float = 20 * GB,
        min_free_bytes: float = 1 * GB,
        command_lag_ticks: int = 0,
    ) -> None:
        self.store = store
        self.keep_bytes = keep_bytes
        self.min_free_bytes = min_free_bytes
        self.used_bytes = 0
        self.free_bytes: int | None = None
        self._space_t = 0.0
        self.ex = ex
        self.control_dt = control_dt
        self.command_lag_ticks = command_lag_ticks
        self.loop_alive = loop_alive
        self._lock = threading.Lock()
        # (recording generation, ring count, event): stamped by any thread, turned into a
        # tick by the writer's (see event())
        self._events: queue.SimpleQueue[tuple[int, int, dict[str, Any]]] = queue.SimpleQueue()
        self._gen = 0  # which recording is open: one more at each begin and split
        self._meta: Meta | None = None
        self._ticks: FrameWriter | None = None
        self._events_fh = None
        self._read = 0  # ring rows consumed (written or lost) in this session
        self._first = 0  # the ring index of the current recording's first row
        self.listeners: list[RowsListener] = []
        self._written = 0
        self._lost = 0
        self._lag = 0
        self._max_lag = 0
        self._t0_wall = 0.0
        self._seen_alive = False  # this session's control process was seen running
        self.error: str | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # -- lifecycle --------------------------------------------------------------------

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="trep-recorder", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self.end("server stopped")
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)

    def begin(self, preset: str | None, config: dict[str, Any], version: int = 0) -> str | None:
        """A new recording for the control session about to start (the ring is empty),
        whose loop starts with mode set `version`, `config`."""
        with self._lock:
            self._end_locked("a new session began")
            self._read = self._written = self._lost = self._lag = self._max_lag = 0
            self._first = 0
            self._gen += 1
            self._seen_alive = False
            return self._open_locked(preset, config, version, {})

    def split(
        self, preset: str | None, config: dict[str, Any], version: int, reason: str, **meta: Any
    ) -> str | None:
        """The current recording ends at the rows drained now and the next one begins
        with the next tick (SPEC §7: one recording per trial); `meta` (Meta fields:
        a training attempt's task and operator) is the new one's.  None while no
        session is recorded."""
        with self._lock:
            if self._meta is None:
                return None
            self._drain_locked()
            self._end_locked(reason)
            self._first = self._read
            self._gen += 1
            self._written = self._lost = 0
            return self._open_locked(preset, config, version, meta)

    def _open_locked(
        self, preset: str | None, config: dict[str, Any], version: int, extra: dict[str, Any]
    ) -> str | None:
        self.error = None
        try:
            self.store.ensure()
            links_u = int(config.get("links_u", 2))
            meta = self.store.create(
                preset,
                self.control_dt,
                links_u,
                settings=settings_of(config, preset, links_u),
                command_lag_ticks=self.command_lag_ticks,
                **extra,
            )
            folder = self.store.folder(meta.id)
            self._ticks = FrameWriter(folder / TICKS).start()
            self._events_fh = (folder / "events.jsonl").open("a", encoding="utf-8")
        except (OSError, RecordingError) as exc:
            self._fail(f"cannot start a recording in {self.store.root}: {_why(exc)}")
            return None
        self._meta = meta
        self._t0_wall = time.time()
        log.info("recording %s started in %s", meta.id, folder)
        self.event("start", preset=preset, config=config, version=version)
        return meta.id

    def end(self, reason: str) -> None:
        with self._lock:
            self._end_locked(reason)

    def _end_locked(self, reason: str) -> None:
        meta = self._meta
        if meta is None:
            return
        self._drain_locked()
        self.event("stop", reason=reason)
        self._write_events_locked()
        err = self._close_files()
        if err is not None:
            self._fail(f"recording {meta.id}: {_why(err)}")
        try:  # as on disk now: a rename or keep mark made while it was recorded stays
            meta = self.store.meta(meta.id)
        except RecordingError:
            pass
        meta.active = False
        meta.lost_ticks = self._lost
        meta.ticks = self._written
        try:
            self.store.write_meta(meta)
        except OSError as exc:
            self._fail(f"recording {meta.id}: cannot finish meta.json: {_why(exc)}")
        log.info(
            "recording %s ended (%s): %d ticks, %d lost", meta.id, reason, self._written, self._lost
        )
        self._meta = self._ticks = self._events_fh = None

    # -- events (any thread) ----------------------------------------------------------

    def event(self, kind: str, **data: Any) -> None:
        """Queue an event, stamped with the wall time and the loop's tick now: the ring's
        count, and the recording it was read in.  The writer thread counts its tick from
        the first row of the recording it lands in, under the lock: stamped here, a
        recording begun meanwhile (a restart, a split) would put it out of order there."""
        gen = self._gen  # (read before the count: a begin or split after it shows)
        self._events.put(
            (gen, self.ex.ring_count(), {"type": kind, "t_wall": time.time(), "tick": 0, **data})
        )

    def _tick_locked(self, gen: int, count: int) -> int:
        """An event's tick in the open recording; one stamped before it began (it came
        as the last one ended) is at its first tick."""
        return max(0, count - self._first) if gen == self._gen else 0

    # -- status -----------------------------------------------------------------------

    def status(self) -> dict[str, Any]:
        meta = self._meta
        return {
            "recording": meta.id if meta else None,
            "name": meta.name if meta else None,
            "ticks": self._written,
            "duration_s": round(self._written * self.control_dt, 3),
            "lost_ticks": self._lost,
            "lag_ms": round(self._lag * self.control_dt * 1e3, 1),
            "max_lag_ms": round(self._max_lag * self.control_dt * 1e3, 1),
            "error": self.error,
            "folder": str(self.store.root),
            "used_bytes": self.used_bytes,
            "free_bytes": self.free_bytes,
            "keep_bytes": self.keep_bytes,
        }

    # -- the thread -------------------------------------------------------------------

    def _run(self) -> None:
        next_t = time.monotonic()
        while not self._stop.is_set():
            next_t += DRAIN_S
            self._stop.wait(max(0.0, next_t - time.monotonic()))
            with self._lock:
                if self._meta is None:
                    self._discard_events()
                    continue
                self._drain_locked()
                self._write_events_locked()
                self._space_locked()
                # The session starts before its process does: only a process that ran
                # (seen alive, or it pushed ticks) and is now gone ends it.
                count = self.ex.ring_count()
                if self.loop_alive():
                    self._seen_alive = True
                elif (self._seen_alive or count > 0) and count == self._read:
                    self._end_locked("the control process stopped")

    def _drain_locked(self) -> None:
        count = self.ex.ring_count()
        if count < self._read:  # the loop restarted under us: nothing of ours is left
            count = self._read
        self._lag = count - self._read
        self._max_lag = max(self._max_lag, self._lag)
        if count == self._read:
            return
        start = max(self._read, count - RING_SLOTS + 1)
        rows = self.ex.ring_read(start, count)
        # Rows the loop may have overwritten while they were copied are not trusted.
        after = self.ex.ring_count()
        first_ok = max(start, after - RING_SLOTS + 1)
        if first_ok > start:
            rows = rows[first_ok - start :]
        lost = first_ok - self._read
        if lost:
            self._lost += lost
            log.error("recorder fell behind: %d ticks lost", lost)
            self.event("fault", what="recorder_lost_ticks", ticks=lost)
        self._read = count
        if self._ticks is None:  # writing failed earlier: count, do not write
            self._lost += len(rows)
            return
        try:
            self._ticks.add(rows)  # one frame, into the OS: survives a kill -9 of this process
            self._written += len(rows)
            rec = self._meta.id if self._meta is not None else ""
            for listen in self.listeners:
                try:  # (a listener's fault must never cost the recording)
                    listen(rec, rows)
                except Exception:
                    log.exception("a recording listener failed; the recording goes on")
        except OSError as exc:
            self._lost += len(rows)
            self._fail(
                f"recording {self._meta.id if self._meta else '?'}: cannot write "
                f"ticks: {_why(exc)}; the control loop runs on, unrecorded"
            )
            self._close_files()  # (the error was reported above)

    def _write_events_locked(self) -> None:
        lines = []
        while True:
            try:
                gen, count, ev = self._events.get_nowait()
                ev["tick"] = self._tick_locked(gen, count)
                lines.append(json.dumps(ev, allow_nan=False, separators=(",", ":")))
            except queue.Empty:
                break
            except ValueError:
                continue  # not JSON-able (a NaN from somewhere): dropped, never raised here
        if not lines or self._events_fh is None:
            return
        try:
            self._events_fh.write("\n".join(lines) + "\n")
            self._events_fh.flush()
        except OSError as exc:
            self._fail(
                f"recording {self._meta.id if self._meta else '?'}: cannot write "
                f"events: {_why(exc)}"
            )
            self._close_files()  # (the error was reported above)

    def _space_locked(self) -> None:
        """Free space first (a full disk stops the recording, not the loop), then the
        retention limit, every SPACE_S."""
        now = time.monotonic()
        if now - self._space_t < SPACE_S and self.free_bytes is not None:
            free = self.free_bytes
        else:
            self._space_t = now
            try:
                free = shutil.disk_usage(self.store.root).free
            except OSError:
                return  # the folder is gone or unreadable: the writes report it
            self.free_bytes = free
            live = self._meta.id if self._meta else None
            try:
                sizes = self.store.sizes()  # measured once for both
                used = sum(sizes.values())
                for rec_id, size in self.store.enforce_retention(self.keep_bytes, live, sizes):
                    log.warning(
                        "retention (--keep-gb %.1f): deleted recording %s (%.2f GB), "
                        "the oldest not marked keep",
                        self.keep_bytes / GB,
                        rec_id,
                        size / GB,
                    )
                    self.event("retention", deleted=rec_id, bytes=size)
                    used -= size
                self.used_bytes = used
            except OSError as exc:
                log.error("cannot apply the retention limit in %s: %s", self.store.root, exc)
        if self._meta is not None and free < self.min_free_bytes:
            self._fail(
                f"recording stopped: only {free / GB:.2f} GB free in {self.store.root} "
                f"(below {self.min_free_bytes / GB:.1f} GB); control goes on unrecorded. "
                "Free space (delete recordings, or lower --keep-gb) and restart the control "
                "process to record again"
            )
            self.event("fault", what="disk_low", free_bytes=free)
            self._end_locked("low disk space")

    def _discard_events(self) -> None:
        while True:
            try:
                self._events.get_nowait()
            except queue.Empty:
                return

    def _close_files(self) -> OSError | None:
        """The ticks' writer finished and the events file closed; the first error."""
        err = None
        for close in (
            self._ticks.finish if self._ticks is not None else None,
            self._events_fh.close if self._events_fh is not None else None,
        ):
            try:
                if close is not None:
                    close()
            except OSError as exc:
                err = err or exc
        self._ticks = self._events_fh = None
        return err

    def _fail(self, message: str) -> None:
        if self.error != message:
            log.error("%s", message)
        self.error = message


def settings_of(config: dict[str, Any], preset_name: str | None, links_u: int) -> dict[str, Any]:
    """A mode document's settings that differ from its preset's defaults (from the
    console's defaults when it has no preset); {} for an unreadable one."""
    from server.control.config import ControlConfig
    from server.control.modes import preset
    from server.errors import ConfigError
    from server.overrides import changed

    try:
        arms = preset(preset_name, links_u) if preset_name else {}
        base = ControlConfig(links_u=links_u, **arms).model_dump(mode="json")
    except (ConfigError, ValueError):
        return {}
    return changed(config, base)


def _why(exc: BaseException) -> str:
    if isinstance(exc, OSError) and exc.strerror:
        where = f" ({exc.filename})" if exc.filename else ""
        return f"{exc.strerror}{where}"
    return str(exc)
