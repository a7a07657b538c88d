"""Compare presets, or sweep a small grid, on a recording (SPEC §8.1 `trep compare`,
`trep sweep`), for the console.

A job is a `trep compare` or `trep sweep` process of its own (nice 10), reading the
recording's folder and writing into its `compare/` or `sweep/` sub-folder: the report
goes with the recording and is deleted with it, and nothing it writes can leave the
recordings folder.  One job at a time (a sweep in the console runs on one local
worker, beside the loop)."""

from __future__ import annotations

import logging
import re
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from server.jobs.runner import Run, Runner
from server.recording.store import RecordingStore

log = logging.getLogger(__name__)

# What may be fetched from a job's folder: the report, its plots, the logs or results.
FILE_RE = {
    "compare": re.compile(r"^[a-z0-9][a-z0-9_-]{0,40}\.(html|md|json|png|csv)$"),
    "sweep": re.compile(r"^(report\.html|results\.parquet|map-[a-z0-9_-]{1,60}\.png)$"),
}
Kind = Literal["compare", "sweep"]
PROGRESS_RE = {
    "compare": re.compile(r"compare: (\d+)/(\d+) done"),
    "sweep": re.compile(r"sweep: (\d+)/(\d+) cells"),
}
WHAT = {"compare": "comparison", "sweep": "sweep"}


@dataclass
class Job(Run):
    presets: list[str] = field(default_factory=list)
    kind: Kind = "compare"
    total: int = 0
    grid: dict[str, list[str]] = field(default_factory=dict)
    done: int = 0

    def progressed(self, match: re.Match[str]) -> None:
        self.done = int(match.group(1))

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


class Comparisons(Runner):
    def __init__(self, store: RecordingStore, model: Path) -> None:
        super().__init__(store, nice=10)
        self.model = model  # the console's model file: its recordings replay on it

    def start(
        self,
        rec_id: str,
        presets: list[str],
        kind: Kind = "compare",
        grid: dict[str, list[str]] | None = None,
    ) -> Job:
        """A `trep compare` (or, with `grid`, a `trep sweep` of the grid's product; its
        keys and values checked by the caller) on the recording, in the background."""
        grid = grid or {}
        points = 1
        for values in grid.values():
            points *= len(values)
        job = Job(rec_id, presets=presets, kind=kind, total=len(presets) * points, grid=grid)
        running = "a {} is running; wait for it to finish"
        self._claim((rec_id, kind), job, lambda r: running.format(WHAT[r.kind]))
        out = self.store.folder(rec_id) / kind
        args = [
            kind,
            str(self.store.folder(rec_id)),
            "--presets",
            ",".join(presets),
            "--out",
            str(out),
            "--model",
            str(self.model),
        ]
        if kind == "compare":
            args.append("--force")
        else:  # a new sweep replaces the last one (its folder would refuse another grid)
            shutil.rmtree(out, ignore_errors=True)
            args += [
                "--jobs",
                "1",
                *(a for k, vs in grid.items() for a in ("--grid", f"{k}={','.join(vs)}")),
            ]
        self._spawn(job, args, PROGRESS_RE[kind], f"the {WHAT[kind]}")
        log.info("%s: %d presets, %d cells, on recording %s", kind, len(presets), job.total, rec_id)
        return job

    def get(self, rec_id: str, kind: Kind = "compare") -> Job | None:
        job = self.jobs.get((rec_id, kind))
        return job if isinstance(job, Job) else None

    def file(self, rec_id: str, name: str, kind: Kind = "compare") -> Path:
        """A finished job's file; FileNotFoundError for anything else."""
        if not FILE_RE[kind].match(name):
            raise FileNotFoundError(name)
        return self._done_file((rec_id, kind), self.store.folder(rec_id) / kind / name)
