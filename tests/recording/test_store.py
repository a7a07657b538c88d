"""The recordings folder: ids, path safety, rename, delete, crash recovery."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from server.control.exchange import RING_FIELDS, RING_ROW
from server.recording.frames import FrameWriter
from server.recording.store import (
    LEGACY_ROW,
    LEGACY_TICKS,
    TICKS,
    RecordingBusyError,
    RecordingError,
    RecordingNotFoundError,
    RecordingStore,
    iter_ticks,
)
from server.signals import LOG_COLUMNS, REDUNDANT_COLUMNS


@pytest.fixture
def store(tmp_path):
    s = RecordingStore(tmp_path / "rec")
    s.ensure()
    return s


def _write(path, rows) -> None:
    """One frame of rows into a ticks file, closed (as the recorder leaves it)."""
    w = FrameWriter(path).start()
    w.add(rows)
    w.finish()


def _finish(store: RecordingStore, rec_id: str) -> None:
    meta = store.meta(rec_id)
    meta.active = False
    store.write_meta(meta)


def test_create_lists_with_the_spec_fields(store):
    a = store.create("sc", 0.001)
    _write(store.root / a.id / TICKS, np.zeros((1500, RING_ROW)))
    b = store.create("dls", 0.001)
    items = store.list()
    assert {i["id"] for i in items} == {a.id, b.id}
    first = next(i for i in items if i["id"] == a.id)
    for key in ("id", "name", "started", "duration_s", "active", "size"):
        assert key in first
    assert first["duration_s"] == pytest.approx(1.5)
    assert first["ticks"] == 1500
    assert first["size"] > 0
    assert first["active"] is True


def test_a_torn_last_frame_is_not_counted_or_read(store):
    m = store.create("sc", 0.001)
    path = store.root / m.id / TICKS
    rows = np.random.default_rng(1).normal(size=(250, RING_ROW))
    w = FrameWriter(path).start()
    w.add(rows[:100])
    w.add(rows[100:])
    w.finish()
    whole = path.read_bytes()
    path.write_bytes(whole[:-7])  # a crash in the middle of the second frame
    assert store.ticks(m.id) == 100
    got = np.vstack([r for _, r in iter_ticks(store.ticks_file(m.id))])
    np.testing.assert_array_equal(got, rows[:100])
    bad = bytearray(whole)
    bad[-3] ^= 0xFF  # a flipped bit in the last frame: its CRC refuses it
    path.write_bytes(bytes(bad))
    assert len(np.vstack([r for _, r in iter_ticks(path)])) == 100


def test_frames_are_lossless_bit_for_bit_including_nan_and_signed_zero(store, tmp_path):
    rows = np.random.default_rng(2).normal(size=(300, RING_ROW)) * 1e-3
    rows[5, 3], rows[6, 3], rows[7, 3], rows[8, 3] = np.nan, -0.0, np.inf, 5e-324
    path = tmp_path / TICKS
    _write(path, rows)
    got = next(iter_ticks(path))[1]
    assert got.tobytes() == rows.tobytes()


def test_a_recording_made_by_an_older_version_reads_with_its_columns_in_place(store):
    m = store.create("sc", 0.001)
    legacy = np.arange(4 * LEGACY_ROW, dtype=float).reshape(4, LEGACY_ROW)
    (store.root / m.id / LEGACY_TICKS).write_bytes(legacy.tobytes() + b"\0" * 10)
    assert store.ticks(m.id) == 4
    rows = next(iter_ticks(store.ticks_file(m.id)))[1]
    homing, nl = LOG_COLUMNS.index("homing"), len(LOG_COLUMNS)
    assert rows.shape == (4, RING_ROW)
    np.testing.assert_array_equal(rows[:, :homing], legacy[:, :homing])
    assert np.all(rows[:, homing] == 0) and np.all(rows[:, -3:-1] == 0)
    assert np.all(np.isnan(rows[:, -1]))  # io_cmd_lag: no box said
    np.testing.assert_array_equal(rows[:, homing + 1 : nl], legacy[:, homing : nl - 1])
    assert np.all(rows[:, nl : nl + len(REDUNDANT_COLUMNS)] == 0)  # a 2-link model's
    np.testing.assert_array_equal(rows[:, nl + len(REDUNDANT_COLUMNS) : -3], legacy[:, nl - 1 :])


def test_a_recording_from_before_the_redundant_arm_reads_in_todays_layout(store):
    m = store.create("sc", 0.001)
    nl, extra = len(LOG_COLUMNS), len(REDUNDANT_COLUMNS)
    prev = np.random.default_rng(3).normal(size=(50, RING_ROW - extra - 1))
    _write(store.root / m.id / TICKS, prev)
    rows = next(iter_ticks(store.ticks_file(m.id)))[1]
    assert rows.shape == (50, RING_ROW) and np.all(rows[:, nl : nl + extra] == 0)
    np.testing.assert_array_equal(rows[:, :nl], prev[:, :nl])
    np.testing.assert_array_equal(rows[:, nl + extra : -1], prev[:, nl:])
    assert np.all(np.isnan(rows[:, -1]))


def test_a_recording_from_before_the_boxs_command_lag_reads_it_as_unsaid(store):
    """Recordings before io_cmd_lag (RING_FIELDS' last) read with it NaN: no box said
    which command it applied, and identification takes the plant's nominal lag."""
    m = store.create("sc", 0.001)
    before = np.random.default_rng(4).normal(size=(30, RING_ROW - 1))
    _write(store.root / m.id / TICKS, before)
    rows = next(iter_ticks(store.ticks_file(m.id)))[1]
    assert rows.shape == (30, RING_ROW) and RING_FIELDS[-1] == "io_cmd_lag"
    np.testing.assert_array_equal(rows[:, :-1], before)
    assert np.all(np.isnan(rows[:, -1]))


@pytest.mark.parametrize(
    "bad",
    [
        "..",
        "../etc",
        "/etc/passwd",
        "20261213-120000-abcd/../..",
        "x" * 300,
        "",
        "%2e%2e",
        "20261213-120000-ABCD",
        "20261213-120000-abcd\0",
    ],
)
def test_anything_but_a_recording_id_is_refused(store, bad):
    with pytest.raises(RecordingError, match="not a recording id"):
        store.folder(bad)


def test_a_symlinked_recording_folder_is_not_followed(store, tmp_path):
    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / "meta.json").write_text("{}")
    (store.root / "20261213-120000-abcd").symlink_to(outside)
    with pytest.raises(RecordingNotFoundError):
        store.folder("20261213-120000-abcd")
    assert "20261213-120000-abcd" not in [i["id"] for i in store.list()]


def test_a_symlinked_file_inside_a_recording_is_refused(store, tmp_path):
    m = store.create("sc", 0.001)
    secret = tmp_path / "secret"
    secret.write_text("x")
    (store.root / m.id / TICKS).symlink_to(secret)
    with pytest.raises(RecordingError, match="link"):
        store.file(m.id, TICKS)


def test_rename_validates_the_name(store):
    m = store.create("sc", 0.001)
    assert store.rename(m.id, "  run 3: vs-upper  ")["name"] == "run 3: vs-upper"
    assert store.meta(m.id).name == "run 3: vs-upper"
    for bad in ("", "   ", "a\nb", "x" * 121):
        with pytest.raises(RecordingError, match="printable"):
            store.rename(m.id, bad)
    with pytest.raises(RecordingNotFoundError):
        store.rename("20991231-235959-0000", "x")


def test_the_active_recording_cannot_be_deleted(store):
    m = store.create("sc", 0.001)
    with pytest.raises(RecordingBusyError, match="being recorded"):
        store.delete(m.id)
    assert (store.root / m.id).is_dir()
    _finish(store, m.id)
    store.delete(m.id)
    assert not (store.root / m.id).exists()


def test_recover_marks_a_dead_servers_recording_interrupted_and_keeps_a_live_ones(store):
    dead = store.create("sc", 0.001)
    meta = store.meta(dead.id)
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    meta.server_pid = p.pid  # a process that has exited
    store.write_meta(meta)
    live = store.create("sc", 0.001)
    meta = store.meta(live.id)
    meta.server_pid = os.getppid()  # alive, and not us
    store.write_meta(meta)
    assert store.recover() == [dead.id]
    got = store.meta(dead.id)
    assert got.active is False and got.interrupted is True
    assert store.meta(live.id).active is True


def test_an_unwritable_folder_is_reported_with_what_to_do(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    with pytest.raises(RecordingError, match=r"not writable.*--recordings"):
        RecordingStore(blocker / "rec").ensure()


def test_a_damaged_meta_is_skipped_in_the_list_and_named_when_asked(store):
    m = store.create("sc", 0.001)
    (store.root / m.id / "meta.json").write_text("{not json")
    assert store.list() == []
    with pytest.raises(RecordingError, match=r"meta\.json"):
        store.meta(m.id)


def test_a_recording_says_how_many_ticks_its_plant_took_to_apply_a_command(tmp_path):
    from server.recording.store import RecordingStore

    store = RecordingStore(tmp_path)
    store.ensure()
    late = store.create("sc", 0.001, command_lag_ticks=1)
    assert store.meta(late.id).command_lag_ticks == 1
    assert store.meta(store.create("sc", 0.001).id).command_lag_ticks == 0
