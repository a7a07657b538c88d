"""A recording's video from the console (SPEC §7): `trep render` in a process of its
own at low priority beside the loop, into the recording's folder (deleted with it).
One render at a time; the live recording renders up to now."""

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

PROGRESS = re.compile(r"render: +(\d+) %")
NAME = "video.mp4"
VState = Literal["running", "done", "failed"]


@dataclass
class VideoJob:
    recording: str
    state: VState = "running"
    progress: float = 0.0
    error: str | None = None
    proc: subprocess.Popen[str] | None = field(default=None, repr=False)

    def status(self) -> dict[str, object]:
        return {"recording": self.recording, "state": self.state,
                "progress": round(self.progress, 3), "error": self.error,
                "video": f"/api/recordings/{self.recording}/video.mp4"
                if self.state == "done" else None}  # fmt: skip


class Videos:
    def __init__(self, store: RecordingStore) -> None:
        self.store = store
        self.jobs: dict[str, VideoJob] = {}
        self._lock = threading.Lock()

    def start(self, rec_id: str) -> VideoJob:
        self.store.meta(rec_id)  # RecordingNotFoundError
        with self._lock:
            running = [j for j in self.jobs.values() if j.state == "running"]
            if running:
                same = running[0].recording == rec_id
                raise RecordingBusyError(
                    f"recording {rec_id}'s video is being rendered ({running[0].progress:.0%})"
                    if same else f"the video of {running[0].recording} is being rendered: "
                    "one at a time, beside the loop"
                )  # fmt: skip
            job = self.jobs[rec_id] = VideoJob(rec_id)
        folder = self.store.folder(rec_id)
        cmd = [sys.executable, "-m", "server.cli", "render", str(folder), "--out",
               str(folder / NAME)]  # fmt: skip
        job.proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                    text=True, preexec_fn=lambda: os.nice(15))  # fmt: skip
        threading.Thread(target=self._watch, args=(job,), name="video", daemon=True).start()
        return job

    def get(self, rec_id: str) -> VideoJob | None:
        return self.jobs.get(rec_id)

    def file(self, rec_id: str) -> Path:
        job = self.jobs.get(rec_id)
        path = self.store.folder(rec_id) / NAME
        if (job is not None and job.state != "done") or not path.is_file() or path.is_symlink():
            raise FileNotFoundError(NAME)
        return path

    def close(self) -> None:
        for job in self.jobs.values():
            if job.proc is not None and job.proc.poll() is None:
                job.proc.terminate()

    def _watch(self, job: VideoJob) -> None:
        assert job.proc is not None and job.proc.stderr is not None
        tail: list[str] = []
        for line in job.proc.stderr:
            m = PROGRESS.search(line)
            if m:
                job.progress = int(m.group(1)) / 100
            tail = [*tail[-4:], line.strip()]
        code = job.proc.wait()
        if code == 0:
            job.state, job.progress = "done", 1.0
        else:
            errors = [t for t in tail if "error" in t.lower()] or tail
            job.state, job.error = "failed", errors[-1] if errors else f"exit {code}"
            log.error("the video of %s failed: %s", job.recording, job.error)
