"""Operator-input CSV (SPEC §8.3): `t, ax0..ax3, b0..b16`, validated row by row."""

from __future__ import annotations

import csv
import logging
import math
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from server.errors import InputFileError
from server.signals import INPUT_COLUMNS, N_AXES

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SessionEvent:
    """What a recorded session's loop applied before tick `tick` (SPEC §7): an e-stop,
    an operator reset (the travel home, or to the ready posture: `ready`), the mode set
    `config` taking effect, and/or a kick of the base (`disturb`, its velocity step in
    m/s: a training task's, §13)."""

    tick: int
    estop: bool = False
    reset: bool = False
    config: dict[str, Any] | None = None
    disturb: float = 0.0
    ready: bool = False


@dataclass(frozen=True)
class InputTrack:
    """Operator input over time; replay holds each row until the next one."""

    t: NDArray[np.float64]  # (N,) s, non-decreasing, >= 0
    axes: NDArray[np.float64]  # (N, 4) in [-1, 1], standard mapping (+y down)
    buttons: NDArray[np.float64]  # (N, 17) in [0, 1]
    # (N,) 1 where the operator was gone (stale input, page closed): the loop zeroed
    # the command at once.  Only a recording knows this; a §8.3 file has none.
    halt: NDArray[np.bool_] | None = None
    # A recording's own session: the modes in force at its first tick and what the
    # loop applied later, in tick order (replayed at their ticks unless ignored).
    start_config: dict[str, Any] | None = None
    events: tuple[SessionEvent, ...] = ()

    @property
    def duration(self) -> float:
        return float(self.t[-1])


def read_input_csv(path: Path) -> InputTrack:
    """The file, validated.  A well-formed file is parsed in one vectorised pass; any
    doubt sends it through the row-by-row reader, whose error names row and column."""
    fast = _read_fast(path)
    return fast if fast is not None else _read_checked(path)


def _read_fast(path: Path) -> InputTrack | None:
    try:
        with path.open(newline="", encoding="utf-8") as fh:
            header = [h.strip() for h in fh.readline().split(",")]
            if sorted(header) != sorted(INPUT_COLUMNS):
                return None
            with warnings.catch_warnings():
                warnings.simplefilter("error")  # an empty file is a warning in numpy
                a = np.loadtxt(fh, delimiter=",", ndmin=2, dtype=np.float64, comments=None)
    except (OSError, ValueError, UnicodeDecodeError, UserWarning):
        return None
    if a.shape[0] == 0 or a.shape[1] != len(INPUT_COLUMNS):
        return None
    a = a[:, [header.index(c) for c in INPUT_COLUMNS]]
    t, axes, buttons = a[:, 0], a[:, 1 : 1 + N_AXES], a[:, 1 + N_AXES :]
    ok = (
        np.isfinite(a).all()
        and (t >= 0.0).all()
        and (np.diff(t) >= 0.0).all()
        and (np.abs(axes) <= 1.0).all()
        and ((buttons >= 0.0) & (buttons <= 1.0)).all()
    )
    return InputTrack(t=t.copy(), axes=axes.copy(), buttons=buttons.copy()) if ok else None


def _read_checked(path: Path) -> InputTrack:
    try:
        fh = path.open(newline="", encoding="utf-8")
    except OSError as exc:
        raise InputFileError(f"cannot open input file {path}: {exc.strerror}") from None
    with fh:
        reader = csv.reader(fh)
        try:
            header = [h.strip() for h in next(reader)]
        except StopIteration:
            raise InputFileError(
                f"{path}: empty file; expected a header row {','.join(INPUT_COLUMNS)}"
            ) from None
        except (csv.Error, UnicodeDecodeError) as exc:
            raise InputFileError(f"{path}: not a readable CSV file ({exc})") from None
        missing = [c for c in INPUT_COLUMNS if c not in header]
        if missing:
            raise InputFileError(
                f"{path}: missing column(s) {', '.join(missing)}; "
                f"SPEC §8.3 needs {','.join(INPUT_COLUMNS)}"
            )
        dupes = {c for c in header if header.count(c) > 1}
        if dupes:
            raise InputFileError(f"{path}: duplicate column(s) {', '.join(sorted(dupes))}")
        extra = [c for c in header if c not in INPUT_COLUMNS]
        if extra:
            log.info("%s: ignoring extra column(s) %s", path, ", ".join(extra))
        idx = [header.index(c) for c in INPUT_COLUMNS]
        rows: list[list[float]] = []
        last_t = -math.inf
        try:
            for n, fields in enumerate(reader, start=1):
                if not fields or all(not f.strip() for f in fields):
                    continue  # blank line
                if len(fields) != len(header):
                    raise InputFileError(
                        f"{path}: data row {n} has {len(fields)} fields, "
                        f"the header has {len(header)}"
                    )
                values = [
                    _value(path, n, c, fields[i]) for c, i in zip(INPUT_COLUMNS, idx, strict=True)
                ]
                t = values[0]
                if t < 0.0:
                    raise InputFileError(f"{path}: data row {n}, column 't': time {t} is negative")
                if t < last_t:
                    raise InputFileError(
                        f"{path}: data row {n}, column 't': time goes backwards "
                        f"({t} after {last_t})"
                    )
                last_t = t
                rows.append(values)
        except (csv.Error, UnicodeDecodeError) as exc:
            raise InputFileError(f"{path}: not a readable CSV file ({exc})") from None
    if not rows:
        raise InputFileError(f"{path}: no data rows after the header")
    a = np.asarray(rows, dtype=float)
    return InputTrack(t=a[:, 0], axes=a[:, 1 : 1 + N_AXES], buttons=a[:, 1 + N_AXES :])


def _value(path: Path, n: int, col: str, text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise InputFileError(
            f"{path}: data row {n}, column '{col}': '{text}' is not a number"
        ) from None
    if not math.isfinite(v):
        raise InputFileError(f"{path}: data row {n}, column '{col}': {text} is not finite")
    if col.startswith("ax") and not -1.0 <= v <= 1.0:
        raise InputFileError(
            f"{path}: data row {n}, column '{col}': axis value {v} is outside [-1, 1]"
        )
    if col.startswith("b") and not 0.0 <= v <= 1.0:
        raise InputFileError(
            f"{path}: data row {n}, column '{col}': button value {v} is outside [0, 1]"
        )
    return v


def write_input_csv(path: Path, track: InputTrack) -> None:
    """The inverse of read_input_csv (for shipped inputs and tests)."""
    a = np.column_stack((track.t, track.axes, track.buttons))
    with path.open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(INPUT_COLUMNS)
        w.writerows([[repr(float(x)) for x in row] for row in a])
