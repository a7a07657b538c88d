"""A tool's run for a recording (server/jobs/runner.py): its progress read off its
stderr, its end and its error kept, and nothing of it left open once it has ended."""

from __future__ import annotations

import re
import time

from server.jobs.runner import Run, Runner
from server.recording.store import RecordingStore

PROGRESS = re.compile(r"(\d+) %")


def _ended(job: Run) -> Run:
    t_end = time.monotonic() + 60.0
    while job.state == "running":
        assert time.monotonic() < t_end, "the run never ended"
        time.sleep(0.05)
    return job


def test_a_finished_run_is_done_and_its_pipe_closed(tmp_path):
    runner = Runner(RecordingStore(tmp_path), nice=5)
    job = Run("r")
    runner._spawn(job, ["--help"], PROGRESS, "a help")
    _ended(job)
    assert job.state == "done" and job.progress == 1.0
    t_end = time.monotonic() + 5.0  # (the watch closes it as it sees the end)
    while not job.proc.stderr.closed:
        assert time.monotonic() < t_end, "the run's stderr was left open"
        time.sleep(0.01)


def test_a_failed_run_keeps_its_error_and_closes_its_pipe(tmp_path):
    runner = Runner(RecordingStore(tmp_path), nice=5)
    job = Run("r")
    runner._spawn(job, ["replay", str(tmp_path / "no-such.csv")], PROGRESS, "a replay")
    _ended(job)
    assert job.state == "failed" and job.error
    t_end = time.monotonic() + 5.0
    while not job.proc.stderr.closed:
        assert time.monotonic() < t_end, "the run's stderr was left open"
        time.sleep(0.01)
