"""A recording's ticks on disk, compact and lossless (SPEC §7): `ticks.trz`, a run of
self-contained zstd frames, one per write of the recorder.

frame = header (FRAME_MAGIC, rows, cols, payload bytes, CRC-32 of the payload)
        + payload: zstd of the rows' float64 bits as 64-bit integers, each minus the
          same column's a tick before (the first row as it is), column by column,
          the eight bytes of each value in eight planes

A smooth signal's bits change little from tick to tick, and a held one (flags, the
operator input, angles on an encoder grid) not at all: the differences are small
integers, whose high-byte planes are runs of zeros that zstd packs tightly.  Measured
on a driven console session: 103 bytes a tick (0.37 GB an hour at 1 kHz; raw 2.0
GB, XOR of the bits 0.45 GB), and the bits come back exactly.  Each frame stands
alone, so after a crash or `kill -9` every frame written is readable; a torn last
frame (or a bad CRC) ends the file.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Iterator
from pathlib import Path
from typing import BinaryIO

import numpy as np
import zstandard as zstd
from numpy.typing import NDArray

FRAME_MAGIC = b"TRZ1"
HEADER = struct.Struct("<4sIIII")  # magic, rows, cols, payload bytes, crc32
LEVEL = 3  # measured: level 9 saves 1 % more for 3x the CPU (4 s of CPU an hour at 3)


def encode(rows: NDArray[np.float64]) -> bytes:
    """One frame of `rows` (n, cols)."""
    rows = np.ascontiguousarray(rows, dtype=np.float64)
    u = rows.view(np.int64)
    x = u.copy()
    x[1:] = u[1:] - u[:-1]  # (wraps on overflow, and so does the sum that undoes it)
    n, cols = rows.shape
    planes = np.ascontiguousarray(x.T).view(np.uint8).reshape(cols, n, 8).transpose(2, 0, 1)
    payload = zstd.ZstdCompressor(level=LEVEL).compress(np.ascontiguousarray(planes).tobytes())
    return HEADER.pack(FRAME_MAGIC, n, cols, len(payload), zlib.crc32(payload)) + payload


def decode(n: int, cols: int, payload: bytes) -> NDArray[np.float64]:
    raw = zstd.ZstdDecompressor().decompress(payload, max_output_size=8 * n * cols)
    planes = np.frombuffer(raw, dtype=np.uint8).reshape(8, cols, n)
    x = np.ascontiguousarray(planes.transpose(1, 2, 0)).view(np.int64).reshape(cols, n).T
    return np.cumsum(x, axis=0, dtype=np.int64).view(np.float64)


class FrameWriter:
    """start() → add(rows)* → finish(); each add is one frame, flushed to the OS (a
    `kill -9` of this process keeps it)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._fh: BinaryIO | None = None
        self.bytes = 0

    def start(self) -> FrameWriter:
        self._fh = self.path.open("ab")
        return self

    def add(self, rows: NDArray[np.float64]) -> None:
        assert self._fh is not None, "start() first"
        data = encode(rows)
        self._fh.write(data)
        self._fh.flush()
        self.bytes += len(data)

    def finish(self) -> None:
        if self._fh is not None:
            fh, self._fh = self._fh, None
            fh.close()


def _frames(fh: BinaryIO) -> Iterator[tuple[int, int, int, int]]:
    """(rows, cols, payload bytes, crc) of each frame, the file positioned at its
    payload; stops at a torn or foreign tail."""
    while True:
        head = fh.read(HEADER.size)
        if len(head) < HEADER.size:
            return
        magic, n, cols, size, crc = HEADER.unpack(head)
        if magic != FRAME_MAGIC or n == 0 or cols == 0:
            return
        start = fh.tell()
        yield n, cols, size, crc
        fh.seek(start + size)
        if fh.tell() != start + size:
            return


def read_frames(path: Path) -> Iterator[NDArray[np.float64]]:
    """Every whole frame's rows, in order."""
    with path.open("rb") as fh:
        for n, cols, size, crc in _frames(fh):
            payload = fh.read(size)
            if len(payload) < size or zlib.crc32(payload) != crc:
                return  # torn by a crash mid-write
            yield decode(n, cols, payload)


def count_rows(path: Path) -> int:
    """Ticks in the whole frames of a file, from the headers alone."""
    total = 0
    end = path.stat().st_size
    with path.open("rb") as fh:
        for n, _cols, size, _crc in _frames(fh):
            if fh.tell() + size > end:
                break
            total += n
    return total
