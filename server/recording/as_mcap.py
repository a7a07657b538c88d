"""A recording as MCAP (JSON-schema channels, so Foxglove plots it), made on the fly
and streamed in pieces: memory stays bounded whatever the length."""

from __future__ import annotations

import json
import math
import re
from collections.abc import Iterator
from typing import Any

from foxglove.messages import FrameTransforms, SceneUpdate

from server.recording import robot3d
from server.recording.store import (
    I_ARMED,
    I_AXES,
    I_BUTTONS,
    I_CONN,
    I_EVENTS,
    I_MODES,
    I_SEQ,
    I_STALE,
    Meta,
    RecordingStore,
    iter_ticks,
    read_events,
)
from server.signals import INT_COLUMNS, N_AXES, N_BUTTONS, log_columns

TOPIC_STATE, TOPIC_INPUT, TOPIC_MODES, TOPIC_EVENTS = "/state", "/input", "/modes", "/events"
THREE_D_S = 0.02  # the 3D channels at 50 Hz: smooth in Foxglove, a fraction of the ticks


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


def state_schema(links_u: int = 2) -> dict[str, Any]:
    """trep.State of a model (a 3-link upper arm adds the columns of SPEC §2.6)."""
    return {
        **_STATE_SCHEMA,
        "properties": {**{c: _num(c) for c in log_columns(links_u)}, **_STATE_SCHEMA["properties"]},
    }


_STATE_SCHEMA = {
    "title": "trep.State",
    "description": "One control tick: the SPEC §8.2 columns (SI units) and the operator "
    "input the loop applied on that tick.",
    "type": "object",
    "properties": {
        "input": {
            "type": "object",
            "properties": {
                "seq": _num("sequence number of the input in use"),
                "stale": {"type": "boolean"},
                "armed": {"type": "boolean"},
                "connected": {"type": "boolean"},
                "axes": {"type": "array", "items": {"type": "number"}},
                "buttons": {"type": "array", "items": {"type": "number"}},
                "events": {
                    "type": "integer",
                    "title": "requests applied before this tick: 1 e-stop, 2 reset (bits)",
                },
                "modes_version": {"type": "integer", "title": "the mode set in force (/modes)"},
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
    "properties": {
        "preset": {"type": ["string", "null"]},
        "config": {"type": "object"},
        "version": {"type": "integer", "title": "as /state input.modes_version"},
    },
}
EVENT_SCHEMA = {
    "title": "trep.Event",
    "description": "Session start/stop, e-stop, reset, faults, replays.",
    "type": "object",
    "properties": {"type": {"type": "string"}, "t_wall": {"type": "number"}},
}


def _state_template(columns: tuple[str, ...]) -> str:
    """One JSON object per tick by %-formatting: ~5x faster than json.dumps per row."""
    parts = [f'"{c}":%d' if c in INT_COLUMNS else f'"{c}":%r' for c in columns]
    ax = ",".join(["%r"] * N_AXES)
    bt = ",".join(["%r"] * N_BUTTONS)
    return (
        "{" + ",".join(parts) + ',"input":{"seq":%d,"stale":%s,"armed":%s,"connected":%s,'
        f'"axes":[{ax}],"buttons":[{bt}],"events":%d,"modes_version":%d' + "}}"
    )


_TEMPLATES = {n: _state_template(log_columns(n)) for n in (2, 3)}
_WIDTHS = {n: len(log_columns(n)) for n in (2, 3)}  # (the first of ROW_COLUMNS)
_NONFINITE = re.compile(r"(?<=[:,\[])-?(?:nan|inf)(?=[,}\]])")
_BOOL = ("false", "true")


def _state_json(row: list[float], links_u: int = 2) -> bytes:
    vals = (
        *row[: _WIDTHS[links_u]],
        row[I_SEQ],
        _BOOL[row[I_STALE] != 0],
        _BOOL[row[I_ARMED] != 0],
        _BOOL[row[I_CONN] != 0],
        *row[I_AXES : I_AXES + N_AXES],
        *row[I_BUTTONS : I_BUTTONS + N_BUTTONS],
        row[I_EVENTS],
        row[I_MODES],
    )
    text = _TEMPLATES[links_u] % vals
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
        (TOPIC_STATE, state_schema(meta.links_u)),
        (TOPIC_INPUT, INPUT_SCHEMA),
        (TOPIC_MODES, MODES_SCHEMA),
        (TOPIC_EVENTS, EVENT_SCHEMA),
    ):
        sid = w.register_schema(schema["title"], "jsonschema", json.dumps(schema).encode())
        ch[topic] = w.register_channel(topic, "json", sid)
    w.add_metadata("recording", {k: str(v) for k, v in meta.__dict__.items()})
    # the robot in 3D, as the live Foxglove server sends it (recording/robot3d.py)
    for topic, cls in ((robot3d.TOPIC_TF, FrameTransforms), (robot3d.TOPIC_SCENE, SceneUpdate)):
        schema = cls.get_schema()
        sid = w.register_schema(schema.name, schema.encoding, schema.data)
        ch[topic] = w.register_channel(topic, schema.encoding, sid)
    trail = robot3d.Trail(points=150, every=5)
    # a training attempt's targets, drawn in its scene (SPEC §13)
    targets = {"targets": meta.task.get("targets", [])} if meta.task else None
    columns = log_columns(meta.links_u)
    every = max(round(THREE_D_S / meta.control_dt), 1)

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

    for k0, rows in iter_ticks(store.ticks_file(rec_id)):
        for j, row in enumerate(rows.tolist()):
            k = k0 + j
            t_ns = t0_ns + k * dt_ns
            row[0] = k * meta.control_dt  # session time (the plant's clock restarts on reset)
            add_events_until(t_ns)
            w.add_message(ch[TOPIC_STATE], t_ns, _state_json(row, meta.links_u), t_ns, k)
            if k % every == 0:
                st = dict(zip(columns, row, strict=False))  # (the model's: the first ones)
                tf = robot3d.transforms(st, t_ns).encode()
                w.add_message(ch[robot3d.TOPIC_TF], t_ns, tf, t_ns, k)
                sc = robot3d.scene(st, t_ns, trail.add(st), targets).encode()
                w.add_message(ch[robot3d.TOPIC_SCENE], t_ns, sc, t_ns, k)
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
        return TOPIC_MODES, {
            "preset": ev.get("preset"),
            "config": ev.get("config"),
            "version": ev.get("version"),
        }
    return TOPIC_EVENTS, ev
