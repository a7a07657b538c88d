"""The recordings folder: one sub-folder per recording, nothing reachable outside it.

<root>/<id>/meta.json      name, start, state (written atomically)
<root>/<id>/ticks.f64      every control tick: RING_ROW float64 values, appended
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
from server.signals import LOG_COLUMNS

ID_RE = re.compile(r"^[0-9]{8}-[0-9]{6}-[0-9a-f]{4}$")
NAME_MAX = 120
ROW_BYTES = 8 * RING_ROW
# A row of ticks.f64: the §8.2 log row, then the input the loop applied (RING_FIELDS).
NL = len(LOG_COLUMNS)
I_SEQ, I_STALE, I_ARMED, I_CONN = (
    NL + RING_FIELDS.index(k) for k in ("input_seq", "stale", "armed", "connected")
)
I_AXES = NL + RING_FIELDS.index("ax0")
I_EVENTS, I_MODES = NL + RING_FIELDS.index("events"), NL + RING_FIELDS.index("modes_version")
I_BUTTONS = NL + RING_FIELDS.index("b0")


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

    def create(self, preset: str | None, control_dt: float) -> Meta:
        now = datetime.now(UTC)
        rec_id = f"{now:%Y%m%d-%H%M%S}-{os.urandom(2).hex()}"
        (self.root / rec_id).mkdir(parents=True)
        meta = Meta(
            id=rec_id,
            name=f"session {now:%Y-%m-%d %H:%M:%S} UTC",
            started=now.isoformat(timespec="milliseconds"),
            preset=preset,
            control_dt=control_dt,
            server_pid=os.getpid(),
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

    def ticks(self, rec_id: str) -> int:
        try:
            return self.file(rec_id, "ticks.f64").stat().st_size // ROW_BYTES
        except FileNotFoundError:
            return 0

    def describe(self, meta: Meta) -> dict:
        folder = self.root / meta.id
        size = sum(
            f.stat().st_size
            for f in folder.iterdir()
            if f.is_file() and not f.name.startswith(("export", "."))
        )
        ticks = self.ticks(meta.id)
        return {
            **asdict(meta),
            "ticks": ticks,
            "duration_s": round(ticks * meta.control_dt, 3),
            "size": size,
        }

    def list(self) -> list[dict]:
        out = []
        if not self.root.is_dir():
            return out
        for p in sorted(self.root.iterdir(), reverse=True):
            if ID_RE.fullmatch(p.name) and p.is_dir() and not p.is_symlink():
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

    def delete(self, rec_id: str) -> None:
        meta = self.meta(rec_id)
        if meta.active:
            raise RecordingBusyError(
                f"recording '{rec_id}' is being recorded; it can be deleted "
                "once the session ends (restart the control process)"
            )
        shutil.rmtree(self.folder(rec_id))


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


def session_time(rows: NDArray[np.float64], k0: int, dt: float) -> NDArray[np.float64]:
    """SPEC §8.2: t is seconds since session start (the plant's clock restarts on reset)."""
    return (k0 + np.arange(len(rows))) * dt
