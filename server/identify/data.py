"""A recording as identification reads it: the servo commands that drove the robot, and
what its encoders and strain gauge said (never a true state: a real testbed has none)."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from server.identify.params import IdentifyError
from server.signals import JOINTS, ROW_COLUMNS, joints

MAX_LAG = 10  # ticks, as --command-lag takes
MIN_SECONDS = 10.0  # less determines nothing of a base that rings at ~1.8 Hz
UNSAID = 3  # held readings in a row that end a fit's segment (1 or 2 are drawn between)
EDGE = 80  # ticks either side for a segment's starting speeds (encoders, gauge)


def needed(joints_: tuple[str, ...]) -> tuple[str, ...]:
    """The columns identification reads of a log of these joints."""
    return ("t", "defl_meas", *(f"q_{j}" for j in joints_), *(f"dq_cmd_{j}" for j in joints_))


@dataclass(frozen=True)
class Measured:
    name: str
    dt: float  # the control step, s
    t: NDArray[np.float64]  # (N,) s
    cmd: NDArray[np.float64]  # (N, joints) the servo commands of each tick, rad/s
    q: NDArray[np.float64]  # (N, joints) the encoders at the start of each tick, rad
    defl: NDArray[np.float64]  # (N,) the strain gauge, m (through the host's calibration)
    lag: int = 0  # ticks from a row's read to the step its command drove (Meta's)
    joints: tuple[str, ...] = JOINTS  # the model's (u3 too on the redundant arm)
    # (N,) what the I/O box said of each row (io_cmd_lag): the step from row r was
    # driven by row r - io_lag[r]'s command; NaN where it said nothing (lag holds)
    io_lag: NDArray[np.float64] | None = None

    @property
    def applied(self) -> NDArray[np.float64]:
        """(N, joints) the command each tick's step was driven by: the row's, `lag` rows back
        or as many as the box said (the first rows' own before it: the run starts at rest)."""
        if self.io_lag is None and not self.lag:
            return self.cmd
        n = len(self.cmd)
        lags = np.full(n, float(self.lag))
        if self.io_lag is not None:
            lags = np.where(np.isfinite(self.io_lag), self.io_lag, lags)
        src = np.clip(np.arange(n) - lags.astype(np.int64), 0, n - 1)
        return self.cmd[src]

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0]) if len(self.t) else 0.0


def _joints_of(columns: Any) -> tuple[str, ...]:
    """The arm a log's columns are of: the redundant one logs q_u3 (SPEC §2.6)."""
    return joints(3 if "q_u3" in columns else 2)


def _from_columns(
    name: str,
    cols: dict[str, NDArray[np.float64]],
    dt: float,
    lag: int = 0,
    joints_: tuple[str, ...] = JOINTS,
) -> Measured:
    missing = [c for c in needed(joints_) if c not in cols]
    if missing:
        raise IdentifyError(f"{name}: not a state log (SPEC §8.2): no column {', '.join(missing)}")
    for c in needed(joints_):
        if not np.all(np.isfinite(cols[c])):
            raise IdentifyError(f"{name}: column {c} holds a non-finite value")
    cmd = np.column_stack([cols[f"dq_cmd_{j}"] for j in joints_])
    q = np.column_stack([cols[f"q_{j}"] for j in joints_])
    defl = cols["defl_meas"]
    io_lag = cols.get("io_cmd_lag")
    said = io_lag[np.isfinite(io_lag)] if io_lag is not None else np.zeros(0)
    bad = said[(said != np.round(said)) | (said < 0) | (said > MAX_LAG)]
    if len(bad):
        raise IdentifyError(
            f"{name}: column io_cmd_lag holds {bad[0]:g}: a count of ticks, 0 to {MAX_LAG}, "
            "or empty where the I/O box said nothing"
        )
    if len(said):
        q, defl = _unheld(io_lag, q, defl)
    else:
        io_lag = None
    m = Measured(name, dt, cols["t"], cmd, q, defl, lag, joints_, io_lag)
    if not np.any(np.abs(cmd) > 1e-9):
        raise IdentifyError(
            f"{name}: no servo commands (dq_cmd_* all zero): nothing drove "
            "the arms, so nothing can be identified; record a calibration "
            "run (trep calibrate, or Calibrate in the page)"
        )
    if m.duration < MIN_SECONDS:
        raise IdentifyError(
            f"{name}: {m.duration:.1f} s is too short to determine anything "
            f"(at least {MIN_SECONDS:.0f} s; a calibration run is 60-120 s)"
        )
    return m


Arr = NDArray[np.float64]


def _unheld(io_lag: Arr, q: Arr, defl: Arr) -> tuple[Arr, Arr]:
    """The readings of ticks that had no fresh status from the box (io_lag NaN: the host
    held the last one) drawn between the fresh ones either side, on the ticks' times:
    held, they would tell the fit the robot had stood still for a tick."""
    fresh = np.isfinite(io_lag)
    if fresh.all():
        return q, defl
    k, at = np.flatnonzero(fresh), np.flatnonzero(~fresh)

    def drawn(a: Arr) -> Arr:
        a = a.copy()
        a[at] = np.interp(at, k, a[k])
        return a

    return np.column_stack([drawn(c) for c in q.T]), drawn(defl)


def _read_folder(path: Path) -> Measured:
    from server.recording.store import I_CMD_LAG, RecordingError, RecordingStore

    store = RecordingStore(path.resolve().parent)
    try:
        meta = store.meta(path.name)
    except RecordingError as exc:
        raise IdentifyError(f"{path}: {exc}") from None
    rows = store.rows(path.name)
    if not len(rows):
        raise IdentifyError(f"{path}: the recording holds no ticks")
    joints_ = joints(meta.links_u)
    cols = {c: rows[:, ROW_COLUMNS.index(c)] for c in needed(joints_)}
    cols["t"] = np.arange(len(rows)) * meta.control_dt
    if rows.shape[1] > I_CMD_LAG:
        cols["io_cmd_lag"] = rows[:, I_CMD_LAG]
    return _from_columns(str(path), cols, meta.control_dt, meta.command_lag_ticks, joints_)


def _read_csv(path: Path) -> Measured:
    import polars as pl

    try:
        frame = pl.read_csv(path, infer_schema_length=0)
    except (OSError, pl.exceptions.PolarsError) as exc:
        raise IdentifyError(f"{path}: not a readable CSV state log: {exc}") from None
    joints_ = _joints_of(frame.columns)
    try:
        cols = {
            c: frame[c].cast(pl.Float64).to_numpy()
            for c in (*needed(joints_), "io_cmd_lag")
            if c in frame.columns
        }
    except pl.exceptions.PolarsError as exc:
        raise IdentifyError(f"{path}: a value is not a number: {exc}") from None
    t = cols.get("t")
    dt = float(np.median(np.diff(t))) if t is not None and len(t) > 1 else 0.001
    said = cols.get("io_cmd_lag")
    # (a CSV with the box's word was made through it: where it said nothing, its lag)
    lag = int(np.nanmedian(said)) if said is not None and np.isfinite(said).any() else 0
    return _from_columns(str(path), cols, dt, lag, joints_)


def _read_mcap(path: Path) -> Measured:
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    from server.recording.as_mcap import TOPIC_STATE

    rows: list[list[float]] = []
    joints_: tuple[str, ...] = ()
    try:
        with path.open("rb") as fh:
            for _s, _c, msg in make_reader(fh).iter_messages(topics=[TOPIC_STATE]):
                m = json.loads(msg.data)
                joints_ = joints_ or _joints_of(m)
                rows.append([float(m.get(c, np.nan)) for c in needed(joints_)])
    except (OSError, McapError, ValueError, TypeError) as exc:
        raise IdentifyError(f"{path}: not a readable recording: {exc}") from None
    if not rows:
        raise IdentifyError(f"{path}: no /state messages")
    a = np.array(rows)
    cols = {c: a[:, i] for i, c in enumerate(needed(joints_))}
    dt = float(np.median(np.diff(cols["t"]))) if len(a) > 1 else 0.001
    return _from_columns(str(path), cols, dt, joints_=joints_)


def load(path: Path) -> Measured:
    """A recording's folder, its MCAP, or a §8.2 CSV (a replay's --out)."""
    if path.is_dir():
        return _read_folder(path)
    if not path.is_file():
        raise IdentifyError(f"{path}: no such recording")
    if path.suffix.lower() == ".mcap":
        return _read_mcap(path)
    if path.suffix.lower() == ".csv":
        return _read_csv(path)
    raise IdentifyError(f"{path}: a recording is a folder, an .mcap or a §8.2 .csv")


def segment_spans(rec: Measured, n_seg: int, edge: int) -> list[tuple[int, int]]:
    """A fit's segments [k0, k1): every n_seg ticks, each ending before a stretch the box
    said nothing of (UNSAID held readings or more in a row: which commands drove those
    steps is a guess, and one such stretch misfit a whole segment, widening every
    interval sixfold), the next starting `edge` after it (its speeds are read ±edge);
    a piece shorter than half a segment is left out."""
    n = len(rec.t)
    bad = np.zeros(n, dtype=bool)
    if rec.io_lag is not None:
        held = np.concatenate([[0], ~np.isfinite(rec.io_lag), [0]]).astype(np.int8)
        ups, downs = np.flatnonzero(np.diff(held) == 1), np.flatnonzero(np.diff(held) == -1)
        for a, b in zip(ups, downs, strict=True):
            if b - a >= UNSAID:
                bad[a:b] = True
    spans, k0 = [], edge
    while k0 < n - n_seg // 2:
        k1 = min(k0 + n_seg, n - edge)
        hit = np.flatnonzero(bad[k0 - edge : k1])
        if not len(hit):
            spans.append((k0, k1))
            k0 += n_seg
            continue
        d = k0 - edge + int(hit[0])
        if d - k0 >= n_seg // 2:
            spans.append((k0, d))
        after = np.flatnonzero(~bad[d:])
        k0 = d + int(after[0]) + edge if len(after) else n
    return spans


def rates_at(t: np.ndarray, q: np.ndarray, k: int, w: int = 10) -> np.ndarray:
    """The joints' speeds at tick k from the encoders (a line through ±10 ms)."""
    sl = slice(k - w, k + w + 1)
    return np.polyfit(t[sl] - t[k], q[sl], 1)[0]


def base_at(rec: Measured, k: int) -> tuple[float, float, float]:
    """The gauge's reading at tick k, its rate and its second derivative: a quartic
    through ±80 ms (the base's period is 0.56 s: a parabola through ±50 ms read the
    rate up to 3 % of the swing low, this 0.12 %; the noise's share 0.4 %)."""
    lo, hi = max(k - EDGE, 0), min(k + EDGE + 1, len(rec.t))
    c = np.polyfit(rec.t[lo:hi] - rec.t[k], rec.defl[lo:hi], 4)
    return float(c[4]), float(c[3]), float(2.0 * c[2])
