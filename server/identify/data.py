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

MIN_SECONDS = 10.0  # less determines nothing of a base that rings at ~1.8 Hz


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

    @property
    def applied(self) -> NDArray[np.float64]:
        """(N, joints) the command each tick's step was driven by: the row's, `lag` rows back
        (the first rows' own before it: the run starts at rest)."""
        if not self.lag:
            return self.cmd
        return np.vstack([np.repeat(self.cmd[:1], self.lag, axis=0), self.cmd[: -self.lag]])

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
    m = Measured(name, dt, cols["t"], cmd, q, cols["defl_meas"], lag, joints_)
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


def _read_folder(path: Path) -> Measured:
    from server.recording.store import RecordingError, RecordingStore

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
            c: frame[c].cast(pl.Float64).to_numpy() for c in needed(joints_) if c in frame.columns
        }
    except pl.exceptions.PolarsError as exc:
        raise IdentifyError(f"{path}: a value is not a number: {exc}") from None
    t = cols.get("t")
    dt = float(np.median(np.diff(t))) if t is not None and len(t) > 1 else 0.001
    return _from_columns(str(path), cols, dt, joints_=joints_)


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
