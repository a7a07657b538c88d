"""A recording, or a replay's log, as a §8.2 CSV: one row a tick, flags as integers.
A download is made on the fly and streamed in pieces; a replay's file appears only
when complete."""

from __future__ import annotations

import io
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import polars as pl
from numpy.typing import NDArray

from server.errors import TrepError
from server.recording.store import RecordingStore, iter_ticks, session_time
from server.signals import INT_COLUMNS, LOG_COLUMNS


def state_frame(rows: NDArray[np.float64], t: NDArray[np.float64] | None = None) -> pl.DataFrame:
    """The §8.2 columns of log rows, `t` replaced where given (polars formats floats
    losslessly, ~10x faster than Python)."""
    cols = {
        name: rows[:, i].astype(np.int64) if name in INT_COLUMNS else rows[:, i]
        for i, name in enumerate(LOG_COLUMNS)
    }
    if t is not None:
        cols["t"] = t
    return pl.DataFrame(cols)


def csv_chunks(store: RecordingStore, rec_id: str) -> Iterator[bytes]:
    meta = store.meta(rec_id)
    header = True
    for k0, rows in iter_ticks(store.file(rec_id, "ticks.f64")):
        frame = state_frame(rows).with_columns(
            pl.Series("t", session_time(rows, k0, meta.control_dt))
        )
        buf = io.BytesIO()
        frame.write_csv(buf, include_header=header)
        header = False
        yield buf.getvalue()
    if header:  # no ticks at all: still a valid CSV with the §8.2 header
        yield (",".join(LOG_COLUMNS) + "\n").encode()


def write_state_csv(path: Path, data: NDArray[np.float64]) -> None:
    """Atomically write a §8.2 state log: the target appears only when complete."""
    frame = state_frame(data)
    path = path.resolve()
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent)
    except OSError as exc:
        raise TrepError(f"cannot write to {path.parent}: {exc.strerror}") from None
    try:
        umask = os.umask(0)
        os.umask(umask)
        os.fchmod(fd, 0o666 & ~umask)  # mkstemp makes 0600; a log is an ordinary file
        with os.fdopen(fd, "wb") as fh:
            frame.write_csv(fh)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
