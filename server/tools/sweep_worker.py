"""What a `trep sweep` worker runs (SPEC §9.1): the compiled tick loaded once when the
worker starts, then one cell per task.  A module of its own, so that a Dask worker
imports only this and the replay, by name (workers need trep-console installed)."""

from __future__ import annotations

import os
import resource
import socket
import time
from collections.abc import Sequence
from typing import Any

from distributed import get_worker
from distributed.diagnostics.plugin import WorkerPlugin

from server.inputfile import InputTrack


class WarmUp(WorkerPlugin):
    """The compiled tick loaded (built, on a machine that has never built it) when a
    worker starts, before its first cell, on every worker that joins the cluster."""

    name = "trep-warm-up"

    def setup(self, worker: Any) -> None:
        from server.control.tick import warm_up

        warm_up()


def input_track(track: InputTrack) -> InputTrack:
    """An input as a task's result: computed again if its worker is lost."""
    return track


def run_cell(track: InputTrack, preset: str, sets: Sequence[str], model: str) -> dict[str, Any]:
    """One cell: its §8.1 figures (streamed: no log kept), its wall time and worker.
    `model`: a shipped model's name (this worker's own copy) or an MJCF file's path."""
    from server.plant.sim import resolve_model
    from server.tools.replay import figures_replay, make_config

    t0 = time.perf_counter()
    cfg = make_config(preset, [*sets, f"sim.model_path={resolve_model(model)}"])
    figures = figures_replay(track, cfg)
    return {**figures, "wall_s": time.perf_counter() - t0, "worker": _worker_name()}


def _worker_name() -> str:
    try:
        return str(get_worker().address)
    except ValueError:  # not on a Dask worker (called directly)
        return f"{socket.gethostname()}:{os.getpid()}"


def peak_rss_mb() -> float:
    """This worker's peak resident memory so far, MB (SPEC §9.1: ≤ 300 an hour-long input)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
