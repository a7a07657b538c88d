"""A recording, or a replay's log, as a §8.2 CSV: one row a tick, flags as integers.
A download is made on the fly and streamed in pieces; a replay's file appears only
when complete."""

from __future__ import annotations

import io
import os
import queue
import tempfile
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from server.errors import TrepError
from server.recording.store import I_CMD_LAG, RecordingStore, iter_ticks, session_time
from server.signals import INT_COLUMNS, LOG_COLUMNS, ROW_COLUMNS, log_columns

if TYPE_CHECKING:
    import polars as pl


def state_frame(
    rows: NDArray[np.float64],
    t: NDArray[np.float64] | None = None,
    columns: tuple[str, ...] = LOG_COLUMNS,
    extra: dict[str, NDArray[np.float64]] | None = None,
) -> pl.DataFrame:
    """The log `columns` (a model's, signals.log_columns) of rows laid out as
    ROW_COLUMNS, `t` replaced where given, `extra` columns after them (polars formats
    floats losslessly, ~10x faster than Python; imported here, off a replay's start-up)."""
    import polars as pl

    cols = {}
    for name in columns:
        i = ROW_COLUMNS.index(name)
        cols[name] = rows[:, i].astype(np.int64) if name in INT_COLUMNS else rows[:, i]
    if t is not None:
        cols["t"] = t
    return pl.DataFrame(cols | (extra or {}))


def csv_chunks(store: RecordingStore, rec_id: str) -> Iterator[bytes]:
    """A recording as CSV: the §8.2 columns, and one made through the I/O box also the
    box's word on each step (io_cmd_lag, for identification from the file)."""
    meta = store.meta(rec_id)
    columns = log_columns(meta.links_u)
    boxed = meta.command_lag_ticks > 0
    header = True
    for k0, rows in iter_ticks(store.ticks_file(rec_id)):
        t = session_time(rows, k0, meta.control_dt)
        said = {"io_cmd_lag": rows[:, I_CMD_LAG]} if boxed else None
        frame = state_frame(rows, t, columns, said)
        buf = io.BytesIO()
        frame.write_csv(buf, include_header=header)
        header = False
        yield buf.getvalue()
    if header:  # no ticks at all: still a valid CSV with the §8.2 header
        yield (",".join((*columns, "io_cmd_lag") if boxed else columns) + "\n").encode()


class StateCsvWriter:
    """A §8.2 state log written while it is made: `start`, `add` pieces of rows (they
    are formatted and appended on a thread of their own, beside a compiled replay
    that has let go of the GIL), `finish`.  The target appears only when complete;
    `abort` (or an error) leaves nothing behind."""

    LENT = 3  # buffers at most: one being filled, one queued, one being written

    def __init__(self, path: Path, links_u: int = 2) -> None:
        self.path = path.resolve()
        self.columns = log_columns(links_u)
        self._queue: queue.Queue[NDArray[np.float64] | None] = queue.Queue()
        self._lent: list[NDArray[np.float64]] = []  # buffers of rows lent by `buffer`
        self._free: queue.SimpleQueue[NDArray[np.float64]] = queue.SimpleQueue()
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None
        self._tmp: Path | None = None

    def start(self) -> StateCsvWriter:
        try:
            fd, tmp = tempfile.mkstemp(
                prefix=f".{self.path.name}.", suffix=".part", dir=self.path.parent
            )
        except OSError as exc:
            raise TrepError(f"cannot write to {self.path.parent}: {exc.strerror}") from None
        umask = os.umask(0)
        os.umask(umask)
        os.fchmod(fd, 0o666 & ~umask)  # mkstemp makes 0600; a log is an ordinary file
        self._tmp = Path(tmp)
        self._thread = threading.Thread(
            target=self._write, args=(os.fdopen(fd, "wb"),), name="csv-writer", daemon=True
        )
        self._thread.start()
        return self

    def add(self, rows: NDArray[np.float64]) -> None:
        """Rows (laid out as ROW_COLUMNS) to append: not copied, so left untouched until
        `finish`, unless they came from `buffer`."""
        self._queue.put(rows)  # (after an error too: the writer hands lent rows back)

    def buffer(self, n: int) -> NDArray[np.float64]:
        """n rows to fill and then `add`: the writer takes them back once written (waits
        for that if all its buffers are out), so a long log streams through the same
        few pieces of memory, warm in the cache."""
        try:
            buf = self._free.get_nowait()
        except queue.Empty:
            buf = self._free.get() if len(self._lent) >= self.LENT else None
        if buf is None or len(buf) < n:
            if buf is not None:
                self._lent = [b for b in self._lent if b is not buf]
            buf = np.empty((n, len(ROW_COLUMNS)))
            self._lent.append(buf)
        return buf[:n]

    def finish(self) -> None:
        self._join()
        if self._error is not None:
            self.abort()
            raise TrepError(f"cannot write {self.path}: {self._error}") from None
        assert self._tmp is not None
        os.replace(self._tmp, self.path)
        self._tmp = None

    def abort(self) -> None:
        self._join()
        if self._tmp is not None:
            self._tmp.unlink(missing_ok=True)
            self._tmp = None

    def _join(self) -> None:
        if self._thread is not None:
            self._queue.put(None)
            self._thread.join()
            self._thread = None

    def _write(self, fh) -> None:
        header = True
        with fh:
            while (rows := self._queue.get()) is not None:
                if self._error is None:
                    try:
                        frame = state_frame(rows, None, self.columns)
                        frame.write_csv(fh, include_header=header)
                        header = False
                    except BaseException as exc:  # told at finish()
                        self._error = exc
                if any(rows.base is b for b in self._lent):  # written (or failed): back
                    self._free.put(rows.base)
            if header and self._error is None:  # no rows at all: still the §8.2 header
                fh.write((",".join(self.columns) + "\n").encode())


def write_state_csv(path: Path, data: NDArray[np.float64], links_u: int = 2) -> None:
    """Atomically write a §8.2 state log: the target appears only when complete."""
    w = StateCsvWriter(path, links_u).start()
    w.add(data)
    w.finish()
