"""Recordings of a real `trep serve`: a kill -9 of everything loses at most the last
second and the next server serves the interrupted recording; a full disk or an
unwritable folder is reported and never stops the control loop."""

from __future__ import annotations

import io
import json
import os
import resource
import signal
import time
import urllib.request

import polars as pl
import pytest
from mcap.reader import make_reader
from websockets.sync.client import connect

from server.recording.store import TICKS, RecordingStore
from tests.conftest import report
from tests.serve_util import ServerProcess, pad_frame


def _drive(srv: ServerProcess, seconds: float) -> float:
    """A page: released, then the stick pushed with the deadman, for `seconds` and until
    the arm answers (at most 15 s: a loaded machine takes its time to arm); returns the
    peak |dq_cmd|."""
    peak = 0.0
    with connect(f"ws://127.0.0.1:{srv.port}/ws", open_timeout=10) as ws:
        ws.recv()
        t0 = time.monotonic()
        seq = 0
        while (t := time.monotonic() - t0) < seconds or (peak <= 0.05 and t < 15.0):
            seq += 1
            ws.send(pad_frame(seq, (0.0, -0.8, 0.0, 0.0), deadman=t > 0.2))
            if seq % 10 == 0:
                peak = max(peak, abs(srv.get("/api/state")["dq_cmd_u2"]))
            time.sleep(0.01)
    return peak


def _download(srv: ServerProcess, path: str) -> bytes:
    with urllib.request.urlopen(srv.url + path, timeout=60) as r:
        return r.read()


@pytest.mark.wallclock("a recording's drain period and a killed server, in real time")
def test_kill_9_loses_at_most_a_second_and_the_next_server_serves_it(tmp_path):
    rec_dir = tmp_path / "rec"
    srv = ServerProcess(tmp_path / "serve1.log", 120, "--recordings", str(rec_dir))
    try:
        srv.wait_healthy()
        _drive(srv, 1.5)
        rec_id = srv.get("/api/health")["recording"]["recording"]
        st = srv.get("/api/state")["status"]
        t_state = time.monotonic()
        os.killpg(srv.proc.pid, signal.SIGKILL)  # the server and its control process
        t_kill = time.monotonic()
        srv.proc.wait(5)
    finally:
        srv.stop()
    ran = st["loop_tick"] + (t_kill - t_state) * 1000.0  # ticks the loop had run, at most
    kept = RecordingStore(rec_dir).ticks(rec_id)  # the whole frames a reader gets
    lost_s = (ran - kept) / 1000.0
    report("recording_kill9", {"ticks_run_upper_bound": ran, "ticks_kept": kept, "lost_s": lost_s})
    assert lost_s <= 1.0, f"kill -9 lost {lost_s:.3f} s of the recording"

    srv2 = ServerProcess(tmp_path / "serve2.log", 120, "--recordings", str(rec_dir))
    try:
        srv2.wait_healthy()
        items = {r["id"]: r for r in srv2.get("/api/recordings")}
        old = items[rec_id]
        assert old["interrupted"] is True and old["active"] is False
        assert old["duration_s"] == pytest.approx(kept / 1000.0)
        assert "interrupted" in srv2.log()
        frame = pl.read_csv(io.BytesIO(_download(srv2, f"/api/recordings/{rec_id}.csv")))
        assert frame.height == kept
        summary = make_reader(io.BytesIO(_download(srv2, f"/api/recordings/{rec_id}.mcap")))
        s = summary.get_summary()
        state = next(c for c in s.channels.values() if c.topic == "/state")
        assert s.statistics.channel_message_counts[state.id] == kept
    finally:
        srv2.stop()


def test_a_full_disk_is_reported_and_the_loop_runs_on(tmp_path):
    srv = ServerProcess(tmp_path / "serve.log", 120)
    try:
        srv.wait_healthy()
        rec_id = srv.get("/api/health")["recording"]["recording"]
        # The disk "fills up" 60 kB (2.5 s of frames) from now: a file-size limit on the
        # running server makes the recording's writes fail as on a full disk (EFBIG;
        # Python ignores SIGXFSZ).
        # Root ignores permission bits, but not this.
        limit = (srv.recordings / rec_id / TICKS).stat().st_size + 60_000
        resource.prlimit(srv.proc.pid, resource.RLIMIT_FSIZE, (limit, limit))
        t0 = time.monotonic()
        while not srv.get("/api/health")["recording"]["error"]:
            assert time.monotonic() - t0 < 30, "the full disk was never reported"
            time.sleep(0.2)
        health = srv.get("/api/health")
        assert health["status"] == "degraded"
        assert "File too large" in health["recording"]["error"]
        assert "control loop runs on" in health["recording"]["error"]
        assert health["control"]["running"]
        tick0 = srv.get("/api/state")["status"]["loop_tick"]
        peak = _drive(srv, 1.0)  # the arm still answers the pad
        tick1 = srv.get("/api/state")["status"]["loop_tick"]
        assert peak > 0.05
        assert tick1 - tick0 > 900
        with connect(f"ws://127.0.0.1:{srv.port}/ws", open_timeout=10) as ws:
            ws.recv()
            tel = json.loads(ws.recv())
            while tel.get("type") != "telemetry":
                tel = json.loads(ws.recv())
        assert "File too large" in tel["recording"]["error"]  # what the console shows
        listed = srv.get("/api/recordings")
        assert listed[0]["id"] == rec_id
        assert 0 < listed[0]["size"] - limit <= 100_000  # what fitted is still there
    finally:
        srv.stop()


def test_an_unwritable_recordings_folder_is_reported_and_the_loop_runs(tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    srv = ServerProcess(tmp_path / "serve.log", 120, "--recordings", str(blocker / "rec"))
    try:
        health = srv.wait_healthy(require_ok=False)
        assert health["status"] == "degraded"
        assert "not writable" in health["recording"]["error"]
        assert "--recordings" in health["recording"]["error"]
        assert _drive(srv, 0.8) > 0.05
        assert srv.get("/api/recordings") == []
    finally:
        srv.stop()
