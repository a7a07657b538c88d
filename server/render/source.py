"""A recording as the video reads it: its own rows (no replay: what the video shows is
what happened), its events and marks, its preset and model."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from server.render.gl import RenderError
from server.signals import ROW_COLUMNS


@dataclass
class Source:
    name: str
    dt: float
    cols: dict[str, NDArray[np.float64]]  # ROW_COLUMNS names -> per-tick values
    links_u: int = 2
    preset: str | None = None
    captions: list[tuple[float, str]] = field(default_factory=list)  # (t, text), by t
    # the phantom as the ground showed it (a session through a link): rows of t and
    # PHANTOM's values and the band's tip radius (mm, NaN: none), by t; None where the
    # session had no link
    phantom: NDArray[np.float64] | None = None

    @property
    def duration(self) -> float:
        return len(self.cols["t"]) * self.dt

    def at(self, t: float) -> int:
        return int(min(max(round(t / self.dt), 0), len(self.cols["t"]) - 1))


PHANTOM = ("x_b", "q_u1", "q_u2", "q_l1", "q_l2", "ee_u_x", "ee_u_y", "ee_l_x", "ee_l_y")


def _caption(ev: dict[str, Any]) -> str | None:
    kind = ev.get("type")
    if kind in ("input", "name", "phantom"):
        return None
    text = ev.get("text") or ev.get("note") or kind
    return f"{kind}: {text}" if kind == "mark" else str(text)


def _folder(path: Path) -> Source:
    from server.recording.store import RecordingError, RecordingStore, read_events

    store = RecordingStore(path.resolve().parent)
    try:
        meta = store.meta(path.name)
    except RecordingError as exc:
        raise RenderError(f"{path}: {exc}") from None
    rows = store.rows(path.name)
    if not len(rows):
        raise RenderError(f"{path}: the recording holds no ticks yet")
    cols = {c: rows[:, i] for i, c in enumerate(ROW_COLUMNS)}
    cols["t"] = np.arange(len(rows)) * meta.control_dt
    caps, ghosts = [], []
    for ev in read_events(store.file(path.name, "events.jsonl")):
        if ev.get("type") == "phantom" and isinstance(ev.get("tick"), (int, float)):
            try:
                band = ev.get("band") if isinstance(ev.get("band"), dict) else {}
                tip = band.get("tip_mm")  # (its band, mm; NaN where it had none)
                tip_mm = float(tip) if isinstance(tip, (int, float)) else math.nan
                ghosts.append(
                    [float(ev["tick"]) * meta.control_dt, *(float(ev[c]) for c in PHANTOM), tip_mm]
                )
            except (KeyError, TypeError, ValueError):
                pass  # (a torn or foreign entry: the video goes on without it)
            continue
        text = _caption(ev)
        if text is not None and isinstance(ev.get("tick"), (int, float)):
            caps.append((float(ev["tick"]) * meta.control_dt, text))
    caps.sort(key=lambda c: c[0])
    phantom = np.array(sorted(ghosts)) if ghosts else None
    return Source(path.name, meta.control_dt, cols, meta.links_u, meta.preset, caps, phantom)


def _csv(path: Path) -> Source:
    import polars as pl

    try:
        frame = pl.read_csv(path, infer_schema_length=0)
        cols = {c: frame[c].cast(pl.Float64).to_numpy() for c in frame.columns}
    except (OSError, pl.exceptions.PolarsError) as exc:
        raise RenderError(f"{path}: not a §8.2 state log: {exc}") from None
    need = ("t", "x_b", "q_u1", "q_u2", "q_l1", "q_l2")
    missing = [c for c in need if c not in cols]
    if missing or len(cols.get("t", [])) < 2:
        raise RenderError(f"{path}: not a §8.2 state log (no {', '.join(missing) or 'rows'})")
    n = len(cols["t"])
    for c in ROW_COLUMNS:
        cols.setdefault(c, np.zeros(n))
    dt = float(np.median(np.diff(cols["t"])))
    caps = [(float(cols["t"][k]), "E-STOP") for k in np.flatnonzero(np.diff(cols["estop"]) > 0)]
    links = 3 if np.any(cols["q_u3"]) else 2
    return Source(path.name, dt, cols, links, None, caps)


def load(path: Path) -> Source:
    """A recording's folder, or a §8.2 CSV (a replay's --out, a recording's export)."""
    if path.is_dir():
        return _folder(path)
    if not path.is_file():
        raise RenderError(f"{path}: no such recording")
    if path.suffix.lower() == ".csv":
        return _csv(path)
    raise RenderError(f"{path}: a recording is a folder (recordings/ID) or a §8.2 .csv")
