"""A recording's signals thinned to a plot's rate: what the console overlays on its live
plots (the live recording's up to now)."""

from __future__ import annotations

from typing import Any

import numpy as np

from server.recording.store import RecordingError, RecordingStore, iter_ticks
from server.signals import ROW_COLUMNS, log_columns

MAX_COLUMNS = 8
MAX_POINTS = 200_000  # an hour at 50 Hz is 180 000


def series(store: RecordingStore, rec_id: str, columns: list[str], hz: float) -> dict[str, Any]:
    """Every k-th tick (k = 1/(hz·dt)) of the named §8.2 columns, with its session time;
    a column the recording's model does not log is refused."""
    meta = store.meta(rec_id)
    known = log_columns(meta.links_u)
    bad = [c for c in columns if c not in known or c == "t"]
    if bad or not columns or len(columns) > MAX_COLUMNS:
        raise ValueError(
            f"columns: 1 to {MAX_COLUMNS} of this recording's log columns "
            f"({', '.join(known[1:])}); not {', '.join(bad) or 'none'}"
        )
    every = max(round(1.0 / (hz * meta.control_dt)), 1)
    idx = [ROW_COLUMNS.index(c) for c in columns]
    out: dict[str, list[np.ndarray]] = {c: [] for c in columns}
    ticks: list[np.ndarray] = []
    for k0, rows in iter_ticks(store.ticks_file(rec_id)):
        first = (-k0) % every  # on ticks that are multiples of `every`, whatever the pieces
        pick = rows[first::every]
        ticks.append(k0 + first + every * np.arange(len(pick)))
        for c, i in zip(columns, idx, strict=True):
            out[c].append(pick[:, i])
        if sum(len(t) for t in ticks) > MAX_POINTS:
            raise RecordingError(
                f"recording '{rec_id}' is too long for {hz:g} Hz: ask for a lower rate"
            )
    t = np.concatenate(ticks) * meta.control_dt if ticks else np.empty(0)
    return {
        "recording": rec_id,
        "hz": 1.0 / (every * meta.control_dt),
        "t": np.round(t, 6).tolist(),
        "columns": {c: np.concatenate(v).tolist() if v else [] for c, v in out.items()},
    }
