"""A recording as MCAP (JSON-schema channels, for Foxglove) and as a §8.2 CSV, each
made on the fly and streamed in pieces: memory stays bounded whatever the length.
Also the way back: a recording's operator input as an InputTrack for replay."""

from __future__ import annotations

import io
import json
import logging
import math
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from server.control.exchange import RING_FIELDS, RING_ROW
from server.errors import InputFileError
from server.inputfile import InputTrack
from server.recording.store import ROW_BYTES, Meta, RecordingStore
from server.signals import INT_COLUMNS, LOG_COLUMNS, N_AXES, N_BUTTONS

log = logging.getLogger(__name__)

BATCH = 20_000  # ticks per piece (20 s at 1 kHz; ~15 MB of floats)
NL = len(LOG_COLUMNS)
I_SEQ, I_STALE, I_ARMED, I_CONN = (
    NL + RING_FIELDS.index(k) for k in ("input_seq", "stale", "armed", "connected")
)
I_AXES = NL + RING_FIELDS.index("ax0")
I_BUTTONS = NL + RING_FIELDS.index("b0")

TOPIC_STATE, TOPIC_INPUT, TOPIC_MODES, TOPIC_EVENTS = "/state", "/input", "/modes", "/events"


def iter_ticks(path: Path, batch: int = BATCH) -> Iterator[tuple[int, NDArray[np.float64]]]:
    """(first tick index, rows) in pieces; a torn last row (a crash mid-write) is dropped."""
    n = path.stat().st_size // ROW_BYTES if path.exists() else 0
    if n == 0:
        return
    mm = np.memmap(path, dtype=np.float64, mode="r", shape=(n, RING_ROW))
    for k in range(0, n, batch):
        yield k, np.array(mm[k : k + batch])


def read_events(path: Path) -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = []
    if not path.exists():
        return out
    with path.open(encoding="utf-8", errors="replace") as fh:
        for line in fh:
            try:
                ev = json.loads(line)
            except ValueError:
                continue  # a torn last line after a crash
            if isinstance(ev, dict) and "type" in ev:
                out.append(ev)
    return out


def _session_time(rows: NDArray[np.float64], k0: int, dt: float) -> NDArray[np.float64]:
    """SPEC §8.2: t is seconds since session start (the plant's clock restarts on reset)."""
    return (k0 + np.arange(len(rows))) * dt


# -- CSV -----------------------------------------------------------------------------


def csv_chunks(store: RecordingStore, rec_id: str) -> Iterator[bytes]:
    import polars as pl

    meta = store.meta(rec_id)
    path = store.file(rec_id, "ticks.f64")
    header = True
    for k0, rows in iter_ticks(path):
        cols: dict[str, Any] = {}
        for i, name in enumerate(LOG_COLUMNS):
            col = rows[:, i]
            cols[name] = col.astype(np.int64) if name in INT_COLUMNS else col
        cols["t"] = _session_time(rows, k0, meta.control_dt)
        buf = io.BytesIO()
        pl.DataFrame(cols).write_csv(buf, include_header=header)
        header = False
        yield buf.getvalue()
    if header:  # no ticks at all: still a valid CSV with the §8.2 header
        yield (",".join(LOG_COLUMNS) + "\n").encode()


# -- MCAP ----------------------------------------------------------------------------


class _Pipe:
    """The file the MCAP writer writes to; what it wrote is taken out piece by piece."""

    def __init__(self) -> None:
        self._parts: list[bytes] = []
        self._pos = 0

    def write(self, data: bytes) -> int:
        self._parts.append(bytes(data))
        self._pos += len(data)
        return len(data)

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        pass

    def take(self) -> bytes:
        out = b"".join(self._parts)
        self._parts.clear()
        return out


def _num(title: str) -> dict[str, Any]:
    return {"type": "number", "title": title}


STATE_SCHEMA = {
    "title": "trep.State",
    "description": "One control tick: the SPEC §8.2 columns (SI units) and the operator "
    "input the loop applied on that tick.",
    "type": "object",
    "properties": {
        **{c: _num(c) for c in LOG_COLUMNS},
        "input": {
            "type": "object",
            "properties": {
                "seq": _num("sequence number of the input in use"),
                "stale": {"type": "boolean"},
                "armed": {"type": "boolean"},
                "connected": {"type": "boolean"},
                "axes": {"type": "array", "items": {"type": "number"}},
                "buttons": {"type": "array", "items": {"type": "number"}},
            },
        },
    },
}
INPUT_SCHEMA = {
    "title": "trep.Input",
    "description": "Operator input as the server received it from the driving page.",
    "type": "object",
    "properties": {
        "seq": {"type": "integer"},
        "t_browser_ms": _num("browser performance.now() when sent"),
        "t_wall": _num("server wall clock on receipt, s"),
        "tick": {"type": "integer"},
        "client": {"type": "integer"},
        "source": {"type": "string"},
        "axes": {"type": "array", "items": {"type": "number"}},
        "buttons": {"type": "array", "items": {"type": "number"}},
    },
}
MODES_SCHEMA = {
    "title": "trep.Modes",
    "description": "The controller configuration in force from this time on.",
    "type": "object",
    "properties": {"preset": {"type": ["string", "null"]}, "config": {"type": "object"}},
}
EVENT_SCHEMA = {
    "title": "trep.Event",
    "description": "Session start/stop, e-stop, reset, faults, replays.",
    "type": "object",
    "properties": {"type": {"type": "string"}, "t_wall": {"type": "number"}},
}


def _state_template() -> str:
    """One JSON object per tick by %-formatting: ~5x faster than json.dumps per row."""
    parts = [f'"{c}":%d' if c in INT_COLUMNS else f'"{c}":%r' for c in LOG_COLUMNS]
    ax = ",".join(["%r"] * N_AXES)
    bt = ",".join(["%r"] * N_BUTTONS)
    return (
        "{" + ",".join(parts) + ',"input":{"seq":%d,"stale":%s,"armed":%s,"connected":%s,'
        f'"axes":[{ax}],"buttons":[{bt}]' + "}}"
    )


_TEMPLATE = _state_template()
_NONFINITE = re.compile(r"(?<=[:,\[])-?(?:nan|inf)(?=[,}\]])")
_BOOL = ("false", "true")


def _state_json(row: list[float]) -> bytes:
    vals = (
        *row[:NL],
        row[I_SEQ],
        _BOOL[row[I_STALE] != 0],
        _BOOL[row[I_ARMED] != 0],
        _BOOL[row[I_CONN] != 0],
        *row[I_AXES : I_AXES + N_AXES],
        *row[I_BUTTONS : I_BUTTONS + N_BUTTONS],
    )
    text = _TEMPLATE % vals
    if "nan" in text or "inf" in text:  # JSON has no NaN/∞ (a hardware plant has no truth)
        text = _NONFINITE.sub("null", text)
    return text.encode()


def mcap_chunks(store: RecordingStore, rec_id: str) -> Iterator[bytes]:
    from mcap.writer import CompressionType, Writer

    meta = store.meta(rec_id)
    events = read_events(store.file(rec_id, "events.jsonl"))
    t0_ns = _start_ns(meta)
    pipe = _Pipe()
    w = Writer(pipe, chunk_size=1 << 20, compression=CompressionType.ZSTD)
    w.start(profile="", library="trep-console")
    ch = {}
    for topic, schema in (
        (TOPIC_STATE, STATE_SCHEMA),
        (TOPIC_INPUT, INPUT_SCHEMA),
        (TOPIC_MODES, MODES_SCHEMA),
        (TOPIC_EVENTS, EVENT_SCHEMA),
    ):
        sid = w.register_schema(schema["title"], "jsonschema", json.dumps(schema).encode())
        ch[topic] = w.register_channel(topic, "json", sid)
    w.add_metadata("recording", {k: str(v) for k, v in meta.__dict__.items()})

    dt_ns = round(meta.control_dt * 1e9)
    ev_i = 0
    seq = 0

    def add_events_until(t_ns: int | None) -> None:
        nonlocal ev_i, seq
        while ev_i < len(events):
            ev = events[ev_i]
            ev_ns = _event_ns(ev, t0_ns, dt_ns)
            if t_ns is not None and ev_ns > t_ns:
                return
            topic, body = _event_message(ev)
            seq += 1
            w.add_message(ch[topic], ev_ns, json.dumps(body).encode(), ev_ns, seq)
            ev_i += 1

    for k0, rows in iter_ticks(store.file(rec_id, "ticks.f64")):
        for j, row in enumerate(rows.tolist()):
            k = k0 + j
            t_ns = t0_ns + k * dt_ns
            row[0] = k * meta.control_dt  # session time (the plant's clock restarts on reset)
            add_events_until(t_ns)
            w.add_message(ch[TOPIC_STATE], t_ns, _state_json(row), t_ns, k)
        yield pipe.take()
    add_events_until(None)
    w.finish()
    yield pipe.take()


def _start_ns(meta: Meta) -> int:
    from datetime import datetime

    return round(datetime.fromisoformat(meta.started).timestamp() * 1e9)


def _event_ns(ev: dict[str, Any], t0_ns: int, dt_ns: int) -> int:
    """An event is placed at the loop tick it was stamped with (same clock as /state)."""
    tick = ev.get("tick")
    if isinstance(tick, int | float) and math.isfinite(tick) and tick >= 0:
        return t0_ns + int(tick) * dt_ns
    t = ev.get("t_wall")
    return round(t * 1e9) if isinstance(t, int | float) and math.isfinite(t) else t0_ns


def _event_message(ev: dict[str, Any]) -> tuple[str, dict[str, Any]]:
    kind = ev.get("type")
    if kind == "input":
        return TOPIC_INPUT, {k: v for k, v in ev.items() if k != "type"}
    if kind in ("modes", "start"):
        return TOPIC_MODES, {"preset": ev.get("preset"), "config": ev.get("config")}
    return TOPIC_EVENTS, ev


# -- back to operator input, for replay ------------------------------------------------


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
