"""A recording back to operator input (an InputTrack) for replay: the input the loop
applied on each tick, from the recording's own files or from its MCAP."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from server.control.exchange import EV_DISTURB, EV_ESTOP, EV_READY, EV_RESET
from server.errors import InputFileError
from server.inputfile import InputTrack, SessionEvent
from server.recording.as_mcap import TOPIC_EVENTS, TOPIC_MODES, TOPIC_STATE
from server.recording.store import (
    I_ARMED,
    I_AXES,
    I_BUTTONS,
    I_CONN,
    I_EVENTS,
    I_MODES,
    I_STALE,
    RecordingStore,
    iter_ticks,
    read_events,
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


def session_events(
    bits: NDArray,
    versions: NDArray,
    configs: dict[int, dict[str, Any]],
    kicks: list[float] | None = None,
) -> tuple[dict[str, Any] | None, tuple[SessionEvent, ...]]:
    """Per tick, the loop's applied requests (EV_* bits) and mode-set version, with the
    configuration of each version and the base kicks' velocity steps in order (from
    the `disturb` events): (modes at the first tick, the events after)."""
    if len(versions) == 0:
        return None, ()
    v = versions.astype(np.int64)
    b = bits.astype(np.int64)
    changed = np.flatnonzero(v[1:] != v[:-1]) + 1
    ticks = sorted(set(np.flatnonzero(b).tolist()) | set(changed.tolist()))
    out = []
    kicks = list(kicks or [])
    for k in ticks:
        config = None
        if k > 0 and v[k] != v[k - 1]:
            config = configs.get(int(v[k]))
            if config is None:
                raise InputFileError(
                    f"the recording applies mode set {v[k]} at tick {k} but does not hold "
                    "it; replay its input alone with --events ignore"
                )
        disturb = 0.0
        if b[k] & EV_DISTURB:
            if not kicks:
                raise InputFileError(
                    f"the recording kicks the base at tick {k} but does not hold by how much; "
                    "replay its input alone with --events ignore"
                )
            disturb = kicks.pop(0)
        out.append(
            SessionEvent(
                k,
                bool(b[k] & EV_ESTOP),
                bool(b[k] & EV_RESET),
                config,
                disturb,
                bool(b[k] & EV_READY),
            )
        )
    return configs.get(int(v[0])), tuple(out)


def mode_configs(events: list[dict[str, Any]]) -> dict[int, dict[str, Any]]:
    """version → configuration, from a recording's start and modes events."""
    return {
        int(ev["version"]): ev["config"]
        for ev in events
        if ev.get("type") in ("start", "modes")
        and isinstance(ev.get("version"), int)
        and isinstance(ev.get("config"), dict)
    }


def base_kicks(events: list[dict[str, Any]]) -> list[float]:
    """The velocity steps of a recording's base kicks, in order (its `disturb` events)."""
    return [
        float(ev["dx_b"])
        for ev in events
        if ev.get("type") == "disturb"
        and isinstance(ev.get("dx_b"), int | float)
        and math.isfinite(ev["dx_b"])
    ]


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


def _shipped(links_u: int) -> str:
    """The shipped model of an upper arm of `links_u` links (its --model name)."""
    from server.plant.sim import SHIPPED_MODELS, links_of, load_model

    names = [n for n, p in SHIPPED_MODELS.items() if links_of(load_model(p)) == links_u]
    return names[0] if names else "FILE"


def track_from_recording(
    store: RecordingStore, rec_id: str, links_u: int | None = None
) -> InputTrack:
    """A recording's applied input and session events; the live one's up to now (what
    the recorder has written: at most DRAIN_S behind), SPEC §7.  `links_u`: the model
    it is to replay on; a recording of the other model is refused (its input and its
    mode sets mean another arm there)."""
    meta = store.meta(rec_id)
    if links_u is not None and meta.links_u != links_u:
        made, here = _shipped(meta.links_u), _shipped(links_u)
        raise InputFileError(
            f"recording {rec_id} was made on the {meta.links_u}-link model ({made}); this "
            f"console runs the {links_u}-link model ({here}): replay it on a console started "
            f"with --model {made}, or headless: trep replay --model {made} --out OUT.csv "
            f"{store.folder(rec_id)}"
        )
    parts, bits, versions = [], [], []
    for _, rows in iter_ticks(store.ticks_file(rec_id)):
        parts.append(applied_input(rows))
        bits.append(rows[:, I_EVENTS])
        versions.append(rows[:, I_MODES])
    if not parts:
        raise InputFileError("the recording holds no control ticks: nothing to replay")
    axes, buttons, halt = (np.concatenate([p[i] for p in parts]) for i in range(3))
    track = track_from_ticks(axes, buttons, halt, meta.control_dt)
    recorded = read_events(store.file(rec_id, "events.jsonl"))
    start, events = session_events(
        np.concatenate(bits), np.concatenate(versions), mode_configs(recorded), base_kicks(recorded)
    )
    return replace(track, start_config=start, events=events)


def track_from_mcap(path: Path) -> tuple[InputTrack, float]:
    """The applied operator input of an MCAP recording's /state channel (and its dt)."""
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    axes: list[list[float]] = []
    buttons: list[list[float]] = []
    flags: list[tuple[bool, bool, bool]] = []  # connected, stale, armed
    times: list[float] = []
    loop: list[tuple[int, int]] = []  # applied requests (EV_* bits), mode-set version
    configs: dict[int, dict[str, Any]] = {}
    kicks: list[dict[str, Any]] = []
    try:
        fh = path.open("rb")
    except OSError as exc:
        raise InputFileError(f"cannot open recording {path}: {exc.strerror}") from None
    with fh:
        try:
            reader = make_reader(fh)
            for _schema, channel, message in reader.iter_messages(
                topics=[TOPIC_STATE, TOPIC_MODES, TOPIC_EVENTS]
            ):
                m = json.loads(message.data)
                if channel.topic == TOPIC_EVENTS:
                    kicks.append(m)
                    continue
                if channel.topic == TOPIC_MODES:
                    if isinstance(m.get("version"), int) and isinstance(m.get("config"), dict):
                        configs[m["version"]] = m["config"]
                    continue
                inp = m["input"]
                axes.append(inp["axes"])
                buttons.append(inp["buttons"])
                flags.append((bool(inp["connected"]), bool(inp["stale"]), bool(inp["armed"])))
                loop.append((int(inp.get("events", 0)), int(inp.get("modes_version", 0))))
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
    lp = np.asarray(loop, dtype=np.int64)
    start, events = session_events(lp[:, 0], lp[:, 1], configs, base_kicks(kicks))
    return replace(track_from_ticks(a, b, halt, dt), start_config=start, events=events), dt
