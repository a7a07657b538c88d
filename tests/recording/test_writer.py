"""The recorder: every tick the loop pushes ends up in the file, in order; falling
behind is counted, never hidden; a write error is reported and the rest goes on."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

from server.control.exchange import RING_ROW, RING_SLOTS, Exchange
from server.recording.store import TICKS, RecordingStore, iter_ticks, read_events
from server.recording.writer import Recorder


@pytest.fixture
def ex():
    e = Exchange.create()
    yield e
    e.close()


def _write(path, rows) -> None:
    """One frame of rows into a ticks file, closed (as the recorder leaves it)."""
    from server.recording.frames import FrameWriter

    w = FrameWriter(path).start()
    w.add(rows)
    w.finish()


def _rows(k0: int, n: int) -> np.ndarray:
    return (k0 + np.arange(n, dtype=float))[:, None] * np.ones(RING_ROW) + np.arange(RING_ROW)


def _push(ex: Exchange, k0: int, n: int) -> None:
    for k, row in zip(range(k0, k0 + n), _rows(k0, n), strict=True):
        ex.ring_push(k, row)


def _all(store: RecordingStore, rec_id: str) -> np.ndarray:
    parts = [r for _, r in iter_ticks(store.ticks_file(rec_id))]
    return np.vstack(parts) if parts else np.zeros((0, RING_ROW))


def test_every_pushed_tick_is_written_in_order_while_the_thread_drains(tmp_path, ex):
    store = RecordingStore(tmp_path)
    rec = Recorder(store, ex, 0.001, loop_alive=lambda: True)
    rec.start()
    rec_id = rec.begin("sc", {"x": 1})
    for k0 in range(0, 6000, 500):  # the loop pushes while the thread drains behind it
        _push(ex, k0, 500)
        time.sleep(0.02)
    rec.event("estop", source="test")
    time.sleep(0.3)
    assert rec.status()["ticks"] == 6000  # drained without being told to
    rec.close()
    np.testing.assert_array_equal(_all(store, rec_id), _rows(0, 6000))
    meta = store.meta(rec_id)
    assert meta.active is False and meta.lost_ticks == 0
    kinds = [e["type"] for e in read_events(store.file(rec_id, "events.jsonl"))]
    assert kinds[0] == "start" and "estop" in kinds and kinds[-1] == "stop"


def test_a_writer_a_whole_ring_behind_counts_the_lost_ticks(tmp_path, ex):
    store = RecordingStore(tmp_path)
    rec = Recorder(store, ex, 0.001, loop_alive=lambda: True)  # no thread: never drains
    rec_id = rec.begin("sc", {})
    n = RING_SLOTS + 1000
    _push(ex, 0, n)
    rec.end("test")
    got = _all(store, rec_id)
    lost = store.meta(rec_id).lost_ticks
    assert lost >= 1000 and lost + len(got) == n
    np.testing.assert_array_equal(got, _rows(n - len(got), len(got)))  # the newest kept
    events = read_events(store.file(rec_id, "events.jsonl"))
    assert any(e["type"] == "fault" and e["what"] == "recorder_lost_ticks" for e in events)


class FullDiskStore(RecordingStore):
    """Its recordings' tick files lead to /dev/full, which answers writes with ENOSPC."""

    full = True

    def create(self, preset, control_dt, links_u=2, **extra):
        meta = super().create(preset, control_dt, links_u, **extra)
        if self.full:
            (self.root / meta.id / TICKS).symlink_to("/dev/full")
        return meta


def test_a_full_disk_is_reported_and_stops_only_the_writing(tmp_path, ex):
    store = FullDiskStore(tmp_path)
    rec = Recorder(store, ex, 0.001, loop_alive=lambda: True)
    rec.begin("sc", {})
    _push(ex, 0, 100)
    rec.end("test")
    st = rec.status()
    assert "No space left on device" in st["error"]
    assert st["lost_ticks"] == 100
    store.full = False  # space again: the next session records
    rec2 = rec.begin("sc", {})
    assert rec2 is not None and rec.status()["error"] is None
    rec.end("test")


def test_an_unwritable_folder_is_reported_not_raised(tmp_path, ex):
    (tmp_path / "file").write_text("x")
    rec = Recorder(RecordingStore(tmp_path / "file" / "rec"), ex, 0.001, lambda: True)
    assert rec.begin("sc", {}) is None
    assert "not writable" in rec.status()["error"]
    _push(ex, 0, 10)
    rec.end("test")  # nothing to end; no exception


def test_the_recording_ends_by_itself_when_the_control_process_dies(tmp_path, ex):
    store = RecordingStore(tmp_path)
    alive = [True]
    rec = Recorder(store, ex, 0.001, loop_alive=lambda: alive[0])
    rec.start()
    rec_id = rec.begin("sc", {})
    _push(ex, 0, 300)
    alive[0] = False
    time.sleep(0.4)
    assert rec.status()["recording"] is None
    meta = store.meta(rec_id)
    assert meta.active is False and store.ticks(rec_id) == 300
    last = read_events(store.file(rec_id, "events.jsonl"))[-1]
    assert last["type"] == "stop" and "control process" in last["reason"]
    rec.close()


def test_events_with_nan_are_dropped_not_fatal(tmp_path, ex):
    store = RecordingStore(tmp_path)
    rec = Recorder(store, ex, 0.001, lambda: True)
    rec_id = rec.begin("sc", {})
    rec.event("input", axes=[float("nan")])
    rec.event("reset", source="test")
    rec.end("test")
    lines = store.file(rec_id, "events.jsonl").read_text().splitlines()
    assert all(json.loads(line)["type"] != "input" for line in lines)
    assert any(json.loads(line)["type"] == "reset" for line in lines)


class Restarting:
    """The exchange, but the control process restarts (its recording ended, the ring
    emptied, the next recording begun) just after the ring's count is read once: an
    event from the page, stamped as the old session ends, is queued in the new one."""

    def __init__(self, ex: Exchange) -> None:
        self.ex, self.rec, self.then = ex, None, None

    def __getattr__(self, name: str):
        return getattr(self.ex, name)

    def ring_count(self) -> int:
        n = self.ex.ring_count()
        then, self.then = self.then, None
        if then is not None:
            then()
        return n


def _restart(ex: Exchange, rec: Recorder) -> None:
    rec.end("control process restarted")
    ex.ring_reset()
    rec.begin("sc", {})


def _split(rec: Recorder) -> None:
    rec.split("sc", {}, 0, "the trial ended")


@pytest.mark.parametrize("boundary", ["restart", "split"])
def test_an_event_stamped_as_a_recording_ends_lands_in_order_in_the_next(tmp_path, ex, boundary):
    store = RecordingStore(tmp_path)
    racing = Restarting(ex)
    rec = Recorder(store, racing, 0.001, lambda: True)
    first = rec.begin("sc", {})
    _push(ex, 0, 5000)
    rec.event("input", seq=1)
    if boundary == "restart":
        racing.then = lambda: _restart(ex, rec)
    else:  # the loop runs on: it pushes before the split drains
        racing.then = lambda: (_push(ex, 5000, 300), _split(rec))
    rec.event("input", seq=2)  # read at the old count, queued after the boundary
    assert racing.then is None  # (the boundary came inside that event)
    k0 = 0 if boundary == "restart" else 5300
    _push(ex, k0, 200)
    rec.event("input", seq=3)
    rec.end("test")
    second = next(r["id"] for r in store.list() if r["id"] != first)
    old = read_events(store.file(first, "events.jsonl"))
    new = read_events(store.file(second, "events.jsonl"))
    assert [e["seq"] for e in old if e["type"] == "input"] == [1]
    ticks = [(e["tick"], e.get("seq")) for e in new]
    assert [s for _t, s in ticks if s is not None] == [2, 3]
    # every event inside its recording, in the order it came: no tick from the old count
    assert all(0 <= t <= 200 for t, _s in ticks), ticks
    assert [t for t, _s in ticks] == sorted(t for t, _s in ticks), ticks


def test_a_session_begun_before_its_process_runs_is_not_ended_early(tmp_path, ex):
    # The supervisor opens the recording, then spawns the process: for a moment the
    # process is not alive yet, and that must not end the new recording.
    store = RecordingStore(tmp_path)
    alive = [False]
    rec = Recorder(store, ex, 0.001, loop_alive=lambda: alive[0])
    rec.start()
    rec_id = rec.begin("sc", {})
    time.sleep(0.35)  # several drains with the process not yet running
    assert rec.status()["recording"] == rec_id
    alive[0] = True
    _push(ex, 0, 100)
    time.sleep(0.25)
    assert rec.status()["recording"] == rec_id and rec.status()["ticks"] == 100
    rec.close()


def _finished(store: RecordingStore, rec_id: str, rows: int, keep: bool = False,
              active: bool = False) -> None:  # fmt: skip
    from server.recording.store import Meta

    (store.root / rec_id).mkdir(parents=True)
    noise = np.random.default_rng(len(rec_id) + rows).normal(size=(rows, RING_ROW))
    _write(store.root / rec_id / TICKS, noise)
    store.write_meta(Meta(id=rec_id, name=rec_id, started="2026-01-01T00:00:00",
                          active=active, keep=keep, server_pid=1))  # fmt: skip


def test_retention_deletes_the_oldest_finished_first_never_the_live_or_a_kept_one(tmp_path):
    store = RecordingStore(tmp_path)
    ids = [f"20260101-00000{i}-aaaa" for i in range(1, 6)]
    for i, rec_id in enumerate(ids):
        _finished(store, rec_id, 2000, keep=(i == 1), active=(i == 0))
    each = store.used_bytes() / 5
    deleted = store.enforce_retention(keep_bytes=2.5 * each, live=ids[4])
    # 0 is being recorded, 1 is kept, 4 is live: 2 and 3 go, oldest first; then it fits
    assert [d for d, _ in deleted] == [ids[2], ids[3]]
    assert sorted(p.name for p in tmp_path.iterdir()) == [ids[0], ids[1], ids[4]]
    assert store.enforce_retention(keep_bytes=0.1, live=ids[4]) == []  # nothing deletable


def test_below_the_free_space_limit_the_recording_stops_cleanly_with_an_alert(tmp_path, ex):
    store = RecordingStore(tmp_path)
    rec = Recorder(store, ex, 0.001, lambda: True, min_free_bytes=1e18)  # never enough
    rec.start()
    rec_id = rec.begin("sc", {})
    _push(ex, 0, 500)
    t_end = time.monotonic() + 3.0
    while rec.status()["recording"] is not None and time.monotonic() < t_end:
        time.sleep(0.05)
    st = rec.status()
    assert st["recording"] is None and st["free_bytes"] > 0
    assert st["error"].startswith("recording stopped: only") and "control goes on" in st["error"]
    meta = store.meta(rec_id)
    assert meta.active is False and meta.ticks == store.ticks(rec_id)
    events = read_events(store.file(rec_id, "events.jsonl"))
    assert any(e["type"] == "fault" and e["what"] == "disk_low" for e in events)
    assert events[-1]["type"] == "stop" and events[-1]["reason"] == "low disk space"
    rec.close()


def test_a_rename_or_keep_mark_made_while_recording_survives_its_end(tmp_path, ex):
    store = RecordingStore(tmp_path)
    rec = Recorder(store, ex, 0.001, lambda: True)
    rec_id = rec.begin("sc", {})
    store.rename(rec_id, "calibration run")
    store.set_keep(rec_id, True)
    rec.end("test")
    meta = store.meta(rec_id)
    assert meta.name == "calibration run" and meta.keep and not meta.active
