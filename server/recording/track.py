"""A recording back to operator input (an InputTrack) for replay: the input the loop
applied on each tick, from the recording's own files or from its MCAP."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from server.errors import InputFileError
from server.inputfile import InputTrack
from server.recording.as_mcap import TOPIC_STATE
from server.recording.store import (
    I_ARMED,
    I_AXES,
    I_BUTTONS,
    I_CONN,
    I_STALE,
    RecordingStore,
    iter_ticks,
)
from server.signals import N_AXES, N_BUTTONS


def applied_input(rows: NDArray[np.float64]) -> tuple[NDArray, NDArray, NDArray]:
    """Per tick, the pad state the controllers acted on: what the loop applied when the
    input was live and armed, neutral (deadman released) otherwise; and where the
    operator was gone (stale or disconnected), which zeroed the command at once."""
    return _applied(
        rows[:, I_AXES : I_AXES + N_AXES],
        rows[:, I_BUTTONS : I_BUTTONS + N_BUTTONS],
        rows[:, I_CONN] != 0,
        rows[:, I_STALE] != 0,
        rows[:, I_ARMED] != 0,
    )


def _applied(axes, buttons, connected, stale, armed) -> tuple[NDArray, NDArray, NDArray]:
    """The loop's own gating (control/loop.py `operator`), over a whole recording."""
    live = connected & ~stale & armed
    return (
        np.where(live[:, None], axes, 0.0),
        np.where(live[:, None], buttons, 0.0),
        stale | ~connected,
    )


def track_from_ticks(axes: NDArray, buttons: NDArray, halt: NDArray, dt: float) -> InputTrack:
    """Change-compressed track: a row at k·dt wherever the applied input changed."""
    n = len(axes)
    if n == 0:
        raise InputFileError("the recording holds no control ticks: nothing to replay")
    both = np.hstack((axes, buttons, halt[:, None]))
    keep = np.ones(n, dtype=bool)
    keep[1:] = np.any(both[1:] != both[:-1], axis=1)
    keep[-1] = True  # the track lasts as long as the recording
    idx = np.flatnonzero(keep)
    return InputTrack(
        t=idx * dt, axes=axes[idx].copy(), buttons=buttons[idx].copy(), halt=halt[idx].copy()
    )


def track_from_recording(store: RecordingStore, rec_id: str) -> InputTrack:
    meta = store.meta(rec_id)
    parts = [applied_input(rows) for _, rows in iter_ticks(store.file(rec_id, "ticks.f64"))]
    if not parts:
        raise InputFileError("the recording holds no control ticks: nothing to replay")
    axes, buttons, halt = (np.concatenate([p[i] for p in parts]) for i in range(3))
    return track_from_ticks(axes, buttons, halt, meta.control_dt)


def track_from_mcap(path: Path) -> tuple[InputTrack, float]:
    """The applied operator input of an MCAP recording's /state channel (and its dt)."""
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    axes: list[list[float]] = []
    buttons: list[list[float]] = []
    flags: list[tuple[bool, bool, bool]] = []  # connected, stale, armed
    times: list[float] = []
    try:
        fh = path.open("rb")
    except OSError as exc:
        raise InputFileError(f"cannot open recording {path}: {exc.strerror}") from None
    with fh:
        try:
            reader = make_reader(fh)
            for _schema, _channel, message in reader.iter_messages(topics=[TOPIC_STATE]):
                m = json.loads(message.data)
                inp = m["input"]
                axes.append(inp["axes"])
                buttons.append(inp["buttons"])
                flags.append((bool(inp["connected"]), bool(inp["stale"]), bool(inp["armed"])))
                times.append(m["t"])
        except (McapError, ValueError, KeyError, TypeError, EOFError) as exc:
            raise InputFileError(
                f"{path}: not a TREP recording readable as MCAP ({type(exc).__name__}: {exc}); "
                "download it again from the console (GET /api/recordings/ID.mcap)"
            ) from None
    if not times:
        raise InputFileError(f"{path}: no /state messages: not a TREP recording, or empty")
    dt = (times[-1] - times[0]) / (len(times) - 1) if len(times) > 1 else 0.001
    dt = round(dt, 9)
    a, b = np.asarray(axes, dtype=np.float64), np.asarray(buttons, dtype=np.float64)
    if a.shape[1:] != (N_AXES,) or b.shape[1:] != (N_BUTTONS,):
        raise InputFileError(f"{path}: /state input has the wrong number of axes or buttons")
    f = np.asarray(flags, dtype=bool)
    a, b, halt = _applied(a, b, f[:, 0], f[:, 1], f[:, 2])
    return track_from_ticks(a, b, halt, dt), dt
