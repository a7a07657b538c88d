"""Compare presets, or sweep a small grid, on a recording, from the console (SPEC §8.1
`trep compare`, `trep sweep`).

A job is a `trep compare` or `trep sweep` process of its own (nice 10, so the control
loop and the web server keep their CPU), reading the recording's folder and writing
into its `compare/` or `sweep/` sub-folder: the report goes with the recording and is
deleted with it, and nothing it writes can leave the recordings folder.  One job at
a time (a sweep in the console runs on one local worker, beside the loop)."""

from __future__ import annotations

import logging
import os
import re
import shutil
import subprocess
import sys
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from server.recording.store import RecordingBusyError, RecordingStore

log = logging.getLogger(__name__)

# What may be fetched from a job's folder: the report, its plots, the logs or results.
FILE_RE = {
    "compare": re.compile(r"^[a-z0-9][a-z0-9_-]{0,40}\.(html|md|json|png|csv)$"),
    "sweep": re.compile(r"^(report\.html|results\.parquet|map-[a-z0-9_-]{1,60}\.png)$"),
}
Kind = Literal["compare", "sweep"]
PROGRESS_RE = {"compare": re.compile(r"compare: (\d+)/(\d+) done"),
               "sweep": re.compile(r"sweep: (\d+)/(\d+) cells")}  # fmt: skip
WHAT = {"compare": "comparison", "sweep": "sweep"}

State = Literal["running", "done", "failed"]


@dataclass
class Job:
    recording: str
    presets: list[str]
    kind: Kind = "compare"
    total: int = 0
    grid: dict[str, list[str]] = field(default_factory=dict)
    state: State = "running"
    done: int = 0
    error: str | None = None
    proc: subprocess.Popen[str] | None = field(default=None, repr=False)

    def status(self, store: RecordingStore) -> dict[str, object]:
        out = store.folder(self.recording) / self.kind
        files = sorted(p.name for p in out.iterdir() if p.is_file()) if self.state == "done" else []
        return {
            "recording": self.recording,
            "presets": self.presets,
            **({"grid": self.grid} if self.kind == "sweep" else {}),
            "state": self.state,
            "done": self.done,
            "total": self.total or len(self.presets),
            "error": self.error,
            "files": files,
            "report": f"/api/recordings/{self.recording}/{self.kind}/report.html"
            if self.state == "done"
            else None,
        }


class Comparisons:
    def __init__(self, store: RecordingStore, model: Path) -> None:
        self.store = store
        self.model = model  # the console's model file: its recordings replay on it
        self.jobs: dict[tuple[str, Kind], Job] = {}
        self._lock = threading.Lock()

    def start(
        self, rec_id: str, presets: list[str], kind: Kind = "compare",
        grid: dict[str, list[str]] | None = None,
    ) -> Job:  # fmt: skip
        """A `trep compare` (or, with `grid`, a `trep sweep` of the grid's product; its
        keys and values checked by the caller) on the recording, in the background."""
        self.store.meta(rec_id)  # RecordingNotFoundError (the live one: up to now)
        grid = grid or {}
        points = 1
        for values in grid.values():
            points *= len(values)
        with self._lock:
            running = [j for j in self.jobs.values() if j.state == "running"]
            if running:
                raise RecordingBusyError(f"a {WHAT[running[0].kind]} is running; wait for it "
                                         "to finish")  # fmt: skip
            job = Job(rec_id, presets, kind, len(presets) * points, grid)
            self.jobs[rec_id, kind] = job
        folder = self.store.folder(rec_id)
        out = folder / kind
        cmd = [sys.executable, "-m", "server.cli", kind, str(folder), "--presets",
               ",".join(presets), "--out", str(out), "--model", str(self.model)]  # fmt: skip
        if kind == "compare":
            cmd.append("--force")
        else:  # a new sweep replaces the last one (its folder would refuse another grid)
            shutil.rmtree(out, ignore_errors=True)
            cmd += ["--jobs", "1", *(a for k, vs in grid.items()
                                     for a in ("--grid", f"{k}={','.join(vs)}"))]  # fmt: skip
        job.proc = subprocess.Popen(
            cmd,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
            preexec_fn=lambda: os.nice(10),
        )
        threading.Thread(target=self._watch, args=(job,), name=kind, daemon=True).start()
        log.info("%s: %d presets, %d cells, on recording %s", kind, len(presets), job.total,
                 rec_id)  # fmt: skip
        return job

    def get(self, rec_id: str, kind: Kind = "compare") -> Job | None:
        return self.jobs.get((rec_id, kind))

    def file(self, rec_id: str, name: str, kind: Kind = "compare") -> Path:
        """A finished job's file; FileNotFoundError for anything else."""
        job = self.jobs.get((rec_id, kind))
        if not FILE_RE[kind].match(name):
            raise FileNotFoundError(name)
        path = self.store.folder(rec_id) / kind / name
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
            m = PROGRESS_RE[job.kind].search(line)
            if m:
                job.done = int(m.group(1))
            tail = [*tail[-4:], line.strip()]
        code = job.proc.wait()
        if code == 0:
            job.state = "done"
        else:
            job.state = "failed"
            errors = [t for t in tail if "error" in t.lower()] or tail
            job.error = errors[-1] if errors else f"trep {job.kind} exited with {code}"
            log.error("%s of %s failed: %s", WHAT[job.kind], job.recording, job.error)
