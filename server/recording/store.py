"""The recordings folder: one sub-folder per recording, nothing reachable outside it.

<root>/<id>/meta.json      name, start, state (written atomically)
<root>/<id>/ticks.trz      every control tick: RING_ROW float64 values, in zstd frames
                           (recording/frames.py; ticks.f64, raw, from older versions)
<root>/<id>/events.jsonl   input as received, mode changes, e-stops, faults
<root>/<id>/export.*       MCAP / CSV, made on demand from the two above
"""

from __future__ import annotations

import json
import os
import re
import shutil
from collections.abc import Iterator
from dataclasses import asdict, dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from server.control.exchange import RING_FIELDS, RING_ROW
from server.errors import TrepError
from server.recording.frames import count_rows, read_frames
from server.signals import LOG_COLUMNS, REDUNDANT_COLUMNS, ROW_COLUMNS

ID_RE = re.compile(r"^[0-9]{8}-[0-9]{6}-[0-9a-f]{4}$")
NAME_MAX = 120
TICKS = "ticks.trz"
LEGACY_TICKS = "ticks.f64"  # raw float64 rows, written by versions before ticks.trz
# A row as versions before `io_cmd_lag` stored it (the last RING_FIELDS), and before
# the redundant arm: without REDUNDANT_COLUMNS either.
NO_LAG_ROW = RING_ROW - 1
PREV_ROW = NO_LAG_ROW - len(REDUNDANT_COLUMNS)
# A legacy (ticks.f64) row had neither the `homing` column nor the `events` and
# `modes_version` fields either.
LEGACY_ROW = PREV_ROW - 3
ROW_BYTES = 8 * LEGACY_ROW
# A stored row: the tick's row (ROW_COLUMNS), then the input the loop applied (RING_FIELDS).
NL = len(ROW_COLUMNS)
I_SEQ, I_STALE, I_ARMED, I_CONN = (
    NL + RING_FIELDS.index(k) for k in ("input_seq", "stale", "armed", "connected")
)
I_AXES = NL + RING_FIELDS.index("ax0")
I_EVENTS, I_MODES = NL + RING_FIELDS.index("events"), NL + RING_FIELDS.index("modes_version")
I_BUTTONS = NL + RING_FIELDS.index("b0")
I_CMD_LAG = NL + RING_FIELDS.index("io_cmd_lag")


class RecordingError(TrepError):
    """A recording cannot be found, read or changed; the message says why."""


class RecordingNotFoundError(RecordingError):
    """No recording by that id in the recordings folder."""


class RecordingBusyError(RecordingError):
    """The recording is being written; the change must wait for the session's end."""


@dataclass
class Meta:
    id: str
    name: str
    started: str  # ISO 8601, UTC
    active: bool = True
    interrupted: bool = False
    lost_ticks: int = 0
    control_dt: float = 0.001
    preset: str | None = None
    server_pid: int = 0  # the server writing it, while active
    ticks: int | None = None  # once finished (counted from the file until then)
    keep: bool = False  # marked by the operator: retention never deletes it
    links_u: int = 2  # the model's upper arm: 3 logs REDUNDANT_COLUMNS (SPEC §2.6)
    task: dict[str, Any] | None = None  # a training attempt's task, as it was (§13)
    operator: str | None = None  # ... and its operator
    # the modes it started with that differ from its preset's defaults (dotted keys;
    # from the console's defaults when no preset was in force)
    settings: dict[str, Any] | None = None
    # ticks from a row's read to the plant's step its command drove (the I/O box's: 1)
    command_lag_ticks: int = 0


class RecordingStore:
    def __init__(self, root: Path) -> None:
        self.root = root.resolve()

    def ensure(self) -> None:
        try:
            self.root.mkdir(parents=True, exist_ok=True)
            probe = self.root / ".write-test"
            probe.write_bytes(b"")
            probe.unlink()
        except OSError as exc:
            raise RecordingError(
                f"recordings folder {self.root} is not writable: "
                f"{exc.strerror}; pass --recordings DIR"
            ) from None

    def folder(self, rec_id: str) -> Path:
        """The folder of a recording; refuses anything that is not one of ours."""
        if not ID_RE.fullmatch(rec_id):
            raise RecordingError(f"'{rec_id}' is not a recording id")
        path = self.root / rec_id
        if path.is_symlink() or not path.is_dir() or path.resolve().parent != self.root:
            raise RecordingNotFoundError(f"no recording '{rec_id}' in {self.root}")
        return path

    def file(self, rec_id: str, name: str) -> Path:
        path = self.folder(rec_id) / name
        if path.is_symlink():
            raise RecordingError(f"recording '{rec_id}': {name} is a link; refused")
        return path

    def create(self, preset: str | None, control_dt: float, links_u: int = 2, **extra: Any) -> Meta:
        now = datetime.now(UTC)
        rec_id = f"{now:%Y%m%d-%H%M%S}-{os.urandom(2).hex()}"
        (self.root / rec_id).mkdir(parents=True)
        meta = Meta(
            id=rec_id,
            # (a training attempt's is named after its task and operator)
            name=extra.pop("name", None) or f"session {now:%Y-%m-%d %H:%M:%S} UTC",
            started=now.isoformat(timespec="milliseconds"),
            preset=preset,
            control_dt=control_dt,
            server_pid=os.getpid(),
            links_u=links_u,
            **extra,
        )
        self.write_meta(meta)
        return meta

    def write_meta(self, meta: Meta) -> None:
        folder = self.root / meta.id
        tmp = folder / ".meta.json.tmp"
        tmp.write_text(json.dumps(asdict(meta), indent=1))
        os.replace(tmp, folder / "meta.json")

    def meta(self, rec_id: str) -> Meta:
        try:
            data = json.loads(self.file(rec_id, "meta.json").read_text())
            return Meta(**data)
        except FileNotFoundError:
            raise RecordingNotFoundError(f"no recording '{rec_id}' in {self.root}") from None
        except (OSError, ValueError, TypeError) as exc:
            raise RecordingError(
                f"recording '{rec_id}' has no readable meta.json ({exc})"
            ) from None

    def ticks_file(self, rec_id: str) -> Path:
        """ticks.trz, or the raw ticks.f64 of a recording made by an older version."""
        path = self.file(rec_id, TICKS)
        legacy = self.file(rec_id, LEGACY_TICKS)
        return legacy if legacy.exists() and not path.exists() else path

    def rows(self, rec_id: str) -> NDArray[np.float64]:
        """Every tick the recording holds so far, whole (ROW_COLUMNS first; none: 0 rows):
        for readers that need all of it at once (identification, a video)."""
        pieces = [rows for _k, rows in iter_ticks(self.ticks_file(rec_id))]
        return np.concatenate(pieces) if pieces else np.empty((0, len(ROW_COLUMNS)))

    def ticks(self, rec_id: str, meta: Meta | None = None) -> int:
        if meta is not None and not meta.active and meta.ticks is not None:
            return meta.ticks
        path = self.ticks_file(rec_id)
        try:
            if path.name == LEGACY_TICKS:
                return path.stat().st_size // ROW_BYTES
            return count_rows(path)
        except FileNotFoundError:
            return 0

    def describe(self, meta: Meta) -> dict:
        folder = self.root / meta.id
        size = sum(
            f.stat().st_size
            for f in folder.iterdir()
            if f.is_file() and not f.name.startswith(("export", "."))
        )
        ticks = self.ticks(meta.id, meta)
        return {
            **asdict(meta),
            "ticks": ticks,
            "duration_s": round(ticks * meta.control_dt, 3),
            "size": size,
        }

    def _folders(self) -> list[Path]:
        """The recordings' folders, oldest first (an id begins with its start time)."""
        if not self.root.is_dir():
            return []
        return sorted(
            p
            for p in self.root.iterdir()
            if ID_RE.fullmatch(p.name) and p.is_dir() and not p.is_symlink()
        )

    def list(self) -> list[dict]:
        out = []
        for p in reversed(self._folders()):
            try:
                out.append(self.describe(self.meta(p.name)))
            except RecordingError:
                continue
        return out

    def recover(self) -> list[str]:
        """Recordings left active by a crashed server become interrupted ones, served like
        any other.  One still written by another live server is left alone."""
        fixed = []
        for item in self.list():
            if item["active"] and not _pid_alive(item["server_pid"]):
                meta = self.meta(item["id"])
                meta.active, meta.interrupted = False, True
                self.write_meta(meta)
                fixed.append(meta.id)
        return fixed

    def rename(self, rec_id: str, name: str) -> dict:
        name = name.strip()
        if not name or len(name) > NAME_MAX or any(ord(c) < 32 for c in name):
            raise RecordingError(f"a name is 1 to {NAME_MAX} printable characters")
        meta = self.meta(rec_id)
        meta.name = name
        self.write_meta(meta)
        return self.describe(meta)

    def set_keep(self, rec_id: str, keep: bool) -> dict:
        """Marked keep: the retention limit never deletes it."""
        meta = self.meta(rec_id)
        meta.keep = keep
        self.write_meta(meta)
        return self.describe(meta)

    def sizes(self) -> dict[str, int]:
        """id → what the recording takes on disk, its exports and comparisons included."""
        return {p.name: _tree_bytes(p) for p in self._folders()}

    def used_bytes(self) -> int:
        return sum(self.sizes().values())

    def enforce_retention(
        self, keep_bytes: float, live: str | None, sizes: dict[str, int] | None = None
    ) -> list[tuple[str, int]]:
        """Delete the oldest finished recordings not marked keep until all of them take
        at most keep_bytes; never the live one.  Returns (id, bytes) of each deleted.
        `sizes` (as sizes() gives them) saves measuring the folders again."""
        sizes = self.sizes() if sizes is None else sizes
        total = sum(sizes.values())
        deleted = []
        for rec_id in sorted(sizes):  # oldest first
            if total <= keep_bytes:
                break
            try:
                meta = self.meta(rec_id)
            except RecordingError:
                continue
            if meta.active or meta.keep or rec_id == live:
                continue
            shutil.rmtree(self.folder(rec_id))
            total -= sizes[rec_id]
            deleted.append((rec_id, sizes[rec_id]))
        return deleted

    def delete(self, rec_id: str) -> None:
        meta = self.meta(rec_id)
        if meta.active:
            raise RecordingBusyError(
                f"recording '{rec_id}' is being recorded; it can be deleted "
                "once the session ends (restart the control process)"
            )
        shutil.rmtree(self.folder(rec_id))


def _tree_bytes(path: Path) -> int:
    total = 0
    for dirpath, _dirs, files in os.walk(path):
        for f in files:
            try:
                total += os.lstat(os.path.join(dirpath, f)).st_size
            except OSError:
                continue
    return total


def _pid_alive(pid: int) -> bool:
    if pid <= 0 or pid == os.getpid():
        return False  # ours: this server has only just started, so it is a leftover
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


# -- reading a recording's files, in pieces ------------------------------------------

BATCH = 20_000  # ticks per piece (20 s at 1 kHz; ~15 MB of floats)


def iter_ticks(path: Path, batch: int = BATCH) -> Iterator[tuple[int, NDArray[np.float64]]]:
    """(first tick index, rows) in pieces of about `batch` ticks; a torn last frame or
    row (a crash mid-write) is dropped.  `path` is a recording's ticks_file()."""
    if not path.exists():
        return
    if path.name == LEGACY_TICKS:
        yield from _iter_legacy(path, batch)
        return
    k, held, count = 0, [], 0
    for rows in read_frames(path):
        held.append(_widened(rows))
        count += len(rows)
        if count >= batch:
            yield k, np.concatenate(held)
            k, held, count = k + count, [], 0
    if held:
        yield k, np.concatenate(held)


def _iter_legacy(path: Path, batch: int) -> Iterator[tuple[int, NDArray[np.float64]]]:
    n = path.stat().st_size // ROW_BYTES
    if n == 0:
        return
    mm = np.memmap(path, dtype=np.float64, mode="r", shape=(n, LEGACY_ROW))
    homing = LOG_COLUMNS.index("homing")
    for k in range(0, n, batch):
        old = np.array(mm[k : k + batch])
        rows = np.zeros((len(old), PREV_ROW))
        rows[:, :homing] = old[:, :homing]  # homing stays 0: it did not exist
        rows[:, homing + 1 : PREV_ROW - 2] = old[:, homing:]
        yield k, _widened(rows)  # (events 0, modes version 0: not recorded then)


def _widened(rows: NDArray[np.float64]) -> NDArray[np.float64]:
    """Rows of an older version (no REDUNDANT_COLUMNS, no io_cmd_lag) in today's layout."""
    if rows.shape[1] == PREV_ROW:
        nl = len(LOG_COLUMNS)
        rows = np.concatenate(
            (rows[:, :nl], np.zeros((len(rows), len(REDUNDANT_COLUMNS))), rows[:, nl:]), axis=1
        )
    if rows.shape[1] == NO_LAG_ROW:  # (no box said: as on the sim)
        rows = np.concatenate((rows, np.full((len(rows), 1), np.nan)), axis=1)
    return rows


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


def session_time(rows: NDArray[np.float64], k0: int, dt: float) -> NDArray[np.float64]:
    """SPEC §8.2: t is seconds since session start (the plant's clock restarts on reset)."""
    return (k0 + np.arange(len(rows))) * dt
