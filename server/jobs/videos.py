"""A recording's video (SPEC §7): `trep render` in a process of its own at low
priority beside the loop, into the recording's folder (deleted with it).  One render
at a time; the live recording renders up to now."""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

from server.jobs.runner import Run, Runner
from server.recording.store import RecordingStore

PROGRESS = re.compile(r"render: +(\d+) %")
NAME = "video.mp4"


@dataclass
class VideoJob(Run):
    def status(self) -> dict[str, object]:
        return {
            "recording": self.recording,
            "state": self.state,
            "progress": round(self.progress, 3),
            "error": self.error,
            "video": f"/api/recordings/{self.recording}/video.mp4"
            if self.state == "done"
            else None,
        }


class Videos(Runner):
    def __init__(self, store: RecordingStore) -> None:
        super().__init__(store, nice=15)

    def start(self, rec_id: str) -> VideoJob:
        def busy(running: Run) -> str:
            if running.recording == rec_id:
                return f"recording {rec_id}'s video is being rendered ({running.progress:.0%})"
            return (
                f"the video of {running.recording} is being rendered: one at a time, "
                "beside the loop"
            )

        job = VideoJob(rec_id)
        self._claim(rec_id, job, busy)
        folder = self.store.folder(rec_id)
        args = ["render", str(folder), "--out", str(folder / NAME)]
        self._spawn(job, args, PROGRESS, "the video")
        return job

    def get(self, rec_id: str) -> VideoJob | None:
        job = self.jobs.get(rec_id)
        return job if isinstance(job, VideoJob) else None

    def file(self, rec_id: str) -> Path:
        return self._done_file(rec_id, self.store.folder(rec_id) / NAME)
