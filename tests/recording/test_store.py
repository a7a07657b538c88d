"""The recordings folder: ids, path safety, rename, delete, crash recovery."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from server.recording.store import (
    ROW_BYTES,
    RecordingBusyError,
    RecordingError,
    RecordingNotFoundError,
    RecordingStore,
)


@pytest.fixture
def store(tmp_path):
    s = RecordingStore(tmp_path / "rec")
    s.ensure()
    return s


def _finish(store: RecordingStore, rec_id: str) -> None:
    meta = store.meta(rec_id)
    meta.active = False
    store.write_meta(meta)


def test_create_lists_with_the_spec_fields(store):
    a = store.create("sc", 0.001)
    (store.root / a.id / "ticks.f64").write_bytes(b"\0" * ROW_BYTES * 1500)
    b = store.create("dls", 0.001)
    items = store.list()
    assert {i["id"] for i in items} == {a.id, b.id}
    first = next(i for i in items if i["id"] == a.id)
    for key in ("id", "name", "started", "duration_s", "active", "size"):
        assert key in first
    assert first["duration_s"] == pytest.approx(1.5)
    assert first["ticks"] == 1500
    assert first["size"] >= ROW_BYTES * 1500
    assert first["active"] is True


def test_a_torn_last_row_is_not_counted(store):
    m = store.create("sc", 0.001)
    (store.root / m.id / "ticks.f64").write_bytes(b"\0" * (ROW_BYTES * 3 + 100))
    assert store.ticks(m.id) == 3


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
    (store.root / m.id / "ticks.f64").symlink_to(secret)
    with pytest.raises(RecordingError, match="link"):
        store.file(m.id, "ticks.f64")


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
