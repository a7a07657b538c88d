"""Compare presets on a recording, from the console (SPEC §8.1 `trep compare`).

A job is a `trep compare` process of its own (nice 10, so the control loop and the
web server keep their CPU), reading the recording's folder and writing into its
`compare/` sub-folder: the report goes with the recording and is deleted with it,
and nothing it writes can leave the recordings folder.  One job at a time."""

from __future__ import annotations

import logging
import os
import re
import subprocess
import sys
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from server.recording.store import RecordingBusyError, RecordingStore

log = logging.getLogger(__name__)

FOLDER = "compare"
# What may be fetched from a job's folder: the report, its plots, the logs.
FILE_RE = re.compile(r"^[a-z0-9][a-z0-9_-]{0,40}\.(html|md|json|png|csv)$")
PROGRESS_RE = re.compile(r"compare: (\d+)/(\d+) done")

State = Literal["running", "done", "failed"]


@dataclass
class Job:
    recording: str
    presets: list[str]
    state: State = "running"
    done: int = 0
    error: str | None = None
    proc: subprocess.Popen[str] | None = field(default=None, repr=False)

    def status(self, store: RecordingStore) -> dict[str, object]:
        out = store.folder(self.recording) / FOLDER
        files = sorted(p.name for p in out.iterdir()) if self.state == "done" else []
        return {
            "recording": self.recording,
            "presets": self.presets,
            "state": self.state,
            "done": self.done,
            "total": len(self.presets),
            "error": self.error,
            "files": files,
            "report": f"/api/recordings/{self.recording}/compare/report.html"
            if self.state == "done"
            else None,
        }


class Comparisons:
    def __init__(self, store: RecordingStore, model: Path) -> None:
        self.store = store
        self.model = model  # the console's model file: its recordings replay on it
        self.jobs: dict[str, Job] = {}
        self._lock = threading.Lock()

    def start(self, rec_id: str, presets: list[str]) -> Job:
        meta = self.store.meta(rec_id)  # RecordingNotFoundError
        if meta.active:
            raise RecordingBusyError(
                f"recording {rec_id} is being written; compare it once its session has ended"
            )
        with self._lock:
            if any(j.state == "running" for j in self.jobs.values()):
                raise RecordingBusyError("a comparison is running; wait for it to finish")
            job = Job(rec_id, presets)
            self.jobs[rec_id] = job
        folder = self.store.folder(rec_id)
        cmd = [
            sys.executable, "-m", "server.cli", "compare", str(folder), "--presets",
            ",".join(presets), "--out", str(folder / FOLDER), "--force", "--model",
            str(self.model),
        ]  # fmt: skip
        job.proc = subprocess.Popen(
            cmd,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
            preexec_fn=lambda: os.nice(10),
        )
        threading.Thread(target=self._watch, args=(job,), name="compare", daemon=True).start()
        log.info("comparing %d presets on recording %s", len(presets), rec_id)
        return job

    def get(self, rec_id: str) -> Job | None:
        return self.jobs.get(rec_id)

    def file(self, rec_id: str, name: str) -> Path:
        """A finished job's file; FileNotFoundError for anything else."""
        job = self.jobs.get(rec_id)
        if not FILE_RE.match(name):
            raise FileNotFoundError(name)
        path = self.store.folder(rec_id) / FOLDER / name
        if (job is not None and job.state != "done") or not path.is_file() or path.is_symlink():
            raise FileNotFoundError(name)
        return path

    def close(self) -> None:
        for job in self.jobs.values():
            if job.proc is not None and job.proc.poll() is None:
                job.proc.terminate()

    def _watch(self, job: Job) -> None:
        assert job.proc is not None and job.proc.stderr is not None
        tail: list[str] = []
        for line in job.proc.stderr:
            m = PROGRESS_RE.search(line)
            if m:
                job.done = int(m.group(1))
            tail = [*tail[-4:], line.strip()]
        code = job.proc.wait()
        if code == 0:
            job.state = "done"
        else:
            job.state = "failed"
            errors = [t for t in tail if "error" in t.lower()] or tail
            job.error = errors[-1] if errors else f"trep compare exited with {code}"
            log.error("comparison of %s failed: %s", job.recording, job.error)
