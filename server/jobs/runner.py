"""One `trep` tool process for a recording: started at a low priority (the control
loop and the web server keep their CPU), its progress read off its stderr, its last
error kept; one at a time per runner."""

from __future__ import annotations

import logging
import os
import re
import subprocess
import sys
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from server.recording.store import RecordingBusyError, RecordingStore

log = logging.getLogger(__name__)

State = Literal["running", "done", "failed"]


@dataclass
class Run:
    """A tool's run on one recording (progress 0..1)."""

    recording: str
    state: State = "running"
    progress: float = 0.0
    error: str | None = None
    proc: subprocess.Popen[str] | None = field(default=None, repr=False)

    def progressed(self, match: re.Match[str]) -> None:
        """Its progress line read (the tool's own wording: `progress` below)."""
        self.progress = int(match.group(1)) / 100


class Runner:
    """The runs of one kind of tool, keyed by recording (and what else tells them apart),
    one running at a time."""

    def __init__(self, store: RecordingStore, nice: int) -> None:
        self.store = store
        self.nice = nice
        self.jobs: dict[object, Run] = {}
        self._lock = threading.Lock()

    def _claim(self, key: object, job: Run, busy: Callable[[Run], str]) -> None:
        """`job` takes its place, unless one is running (RecordingBusyError: `busy`)."""
        self.store.meta(job.recording)  # RecordingNotFoundError (the live one: up to now)
        with self._lock:
            running = [j for j in self.jobs.values() if j.state == "running"]
            if running:
                raise RecordingBusyError(busy(running[0]))
            self.jobs[key] = job

    def _spawn(self, job: Run, args: list[str], progress: re.Pattern[str], what: str) -> None:
        """`trep ARGS...` for the job, watched in a thread: `progress`, the tool's
        progress line; `what`, the job's name in its errors."""
        job.proc = subprocess.Popen(
            [sys.executable, "-m", "server.cli", *args],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
            preexec_fn=lambda: os.nice(self.nice),
        )
        watch = threading.Thread(
            target=self._watch, args=(job, args[0], progress, what), name=args[0], daemon=True
        )
        watch.start()

    def _done_file(self, key: object, path: Path) -> Path:
        """A finished run's file; FileNotFoundError for anything else."""
        job = self.jobs.get(key)
        if (job is not None and job.state != "done") or not path.is_file() or path.is_symlink():
            raise FileNotFoundError(path.name)
        return path

    def close(self) -> None:
        for job in self.jobs.values():
            if job.proc is not None and job.proc.poll() is None:
                job.proc.terminate()

    def _watch(self, job: Run, tool: str, progress: re.Pattern[str], what: str) -> None:
        assert job.proc is not None and job.proc.stderr is not None
        tail: list[str] = []
        with job.proc.stderr:  # (closed at its end: an unclosed pipe per run otherwise)
            for line in job.proc.stderr:
                m = progress.search(line)
                if m:
                    job.progressed(m)
                tail = [*tail[-4:], line.strip()]
        code = job.proc.wait()
        if code == 0:
            job.state, job.progress = "done", 1.0
        else:
            errors = [t for t in tail if "error" in t.lower()] or tail
            job.state = "failed"
            job.error = errors[-1] if errors else f"trep {tool} exited with {code}"
            log.error("%s of %s failed: %s", what, job.recording, job.error)
