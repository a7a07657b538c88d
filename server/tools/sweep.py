"""`trep sweep` (SPEC §8.1, §9.1): inputs × presets × grid values, one replay per cell,
on Dask distributed.

Each cell is a Dask task whose result is its §8.1 figures (`figures_replay`, streamed:
no log is kept or written).  Local runs start a `LocalCluster` of single-threaded
worker processes; `--dask ADDRESS` uses a running scheduler and its workers (they need
this package installed, the same version: a cell's key names the code).  A worker
loads the compiled tick once (`WarmUp`, at its start); a lost worker's cells are run
again elsewhere by the scheduler, and since a replay is deterministic its results
equal a local run's.

The folder is the sweep's state: `cells/<key>.json` per finished cell, written as it
arrives (an interrupted sweep loses only the cells in flight), then
`results.parquet` (one row per cell) and `report.html`.  A cell's key hashes its
input's content, preset, settings, model file and the code's version, so a rerun into
the same folder runs only what is missing."""

from __future__ import annotations

import hashlib
import json
import logging
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from server.errors import TrepError
from server.inputfile import InputTrack
from server.merit import followed
from server.overrides import Grid, parse_grid
from server.tools.compare import FIGURES

log = logging.getLogger(__name__)

Say = Callable[[str], None]
SWEEP_FILE = "sweep.json"  # what the folder holds: refused if another sweep's
CONNECT_TIMEOUT = "20s"  # to reach a scheduler (a cluster's may be busy starting)
CLOSE_TIMEOUT = 30.0  # s, to close the client and a local cluster (one hung a CI run)


def parse_sweep_grid(specs: Sequence[str], presets: Sequence[str], sets: Sequence[str]) -> Grid:
    """The grid checked against every preset's replay config (the sim's keys included)."""
    from server.tools.replay import make_config

    return parse_grid(specs, presets, lambda p, kv: make_config(p, [*sets, *kv]))


def code_version() -> str:
    """What a cell's figures depend on besides its inputs: the compiled sources (the jit
    cache's own name hashes them) and the replay and figure code."""
    from server.jit import CACHE_DIR

    here = Path(__file__).resolve().parent.parent
    digest = hashlib.sha1(CACHE_DIR.name.encode())
    for rel in (
        "tools/figures.py",
        "tools/replay.py",
        "inputfile.py",
        "overrides.py",
        "control/modes.py",
    ):
        digest.update((here / rel).read_bytes())
    return digest.hexdigest()[:16]


def track_digest(track: InputTrack) -> str:
    digest = hashlib.sha1()
    for a in (track.t, track.axes, track.buttons, track.halt):
        if a is not None:
            digest.update(np.ascontiguousarray(a).tobytes())
    return digest.hexdigest()[:16]


def compact(track: InputTrack) -> InputTrack:
    """The track with each row equal to the one before it dropped (a replay holds a row
    until the next, so nothing any tick sees changes; the last row, which ends the
    replay, is kept): a recording's 1 kHz track becomes its few changes, cheap to ship
    to a cluster."""
    pad = np.hstack([track.axes, track.buttons])
    halt = track.halt if track.halt is not None else np.zeros(len(track.t), dtype=bool)
    keep = np.ones(len(pad), dtype=bool)
    keep[1:] = (pad[1:] != pad[:-1]).any(axis=1) | (halt[1:] != halt[:-1])
    keep[-1] = True
    return InputTrack(
        track.t[keep],
        track.axes[keep],
        track.buttons[keep],
        None if track.halt is None else track.halt[keep],
    )


@dataclass(frozen=True)
class Cell:
    input: str  # the input as named on the command line
    digest: str  # its content's
    preset: str
    point: tuple[tuple[str, str], ...]  # the grid's (key, value) pairs

    def key(self, model: str, version: str) -> str:
        text = json.dumps([self.digest, self.preset, self.point, model, version])
        return hashlib.sha1(text.encode()).hexdigest()[:20]


def prepare_folder(out: Path, definition: dict[str, Any]) -> None:
    """A new or empty folder, or one holding this same sweep (resumed); anything else is
    refused, so a sweep never mixes into another's folder."""
    if out.exists() and not out.is_dir():
        raise TrepError(f"--out {out} is a file, not a folder")
    marker = out / SWEEP_FILE
    if out.is_dir() and any(out.iterdir()):
        if not marker.is_file():
            raise TrepError(f"--out {out} is not empty and holds no sweep; choose another folder")
        try:
            before = json.loads(marker.read_text())
        except (OSError, ValueError) as exc:
            raise TrepError(f"{marker} is unreadable ({exc}); choose another folder") from None
        if before != definition:
            raise TrepError(
                f"--out {out} holds another sweep (its {SWEEP_FILE} differs: other "
                "inputs, presets, grid or model); choose another folder"
            )
    try:
        (out / "cells").mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise TrepError(f"cannot make the output folder {out}: {exc.strerror}") from None
    _write_atomic(marker, json.dumps(definition, indent=2) + "\n")


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.part")
    tmp.write_text(text)
    os.replace(tmp, path)


def run_sweep(
    tracks: dict[str, InputTrack],
    presets: Sequence[str],
    grid: Grid,
    out: Path,
    model: str,
    sets: Sequence[str] = (),
    jobs: int | None = None,
    dask: str | None = None,
    say: Say | None = None,
) -> list[dict[str, Any]]:
    """Run every cell not already in `out` (on a local cluster of `jobs` workers, or on
    the Dask scheduler at `dask`); write results.parquet and report.html; return the
    rows (one per cell, in the product's order)."""
    from server.plant.sim import resolve_model

    say = say or (lambda _m: None)
    # the model's content is part of each cell's key; a worker resolves the name itself
    model_key = f"{model}:{hashlib.sha1(resolve_model(model).read_bytes()).hexdigest()[:16]}"
    version = code_version()
    digests = {name: track_digest(t) for name, t in tracks.items()}
    if len(set(digests.values())) < len(digests):
        raise TrepError("two inputs hold the same operator input: give each once")
    cells = [
        Cell(name, digests[name], p, point)
        for name in tracks
        for p in presets
        for point in grid.points()
    ]
    definition = {
        "inputs": digests,
        "presets": list(presets),
        "grid": dict(zip(grid.keys, grid.values, strict=True)),
        "model": model,
        "sets": list(sets),
    }
    prepare_folder(out, json.loads(json.dumps(definition)))  # (as the folder holds it)
    keys = {c: c.key(f"{model_key} {json.dumps(list(sets))}", version) for c in cells}
    done = {c: r for c in cells if (r := _read_cell(out, keys[c])) is not None}
    todo = [c for c in cells if c not in done]
    say(
        f"sweep: {len(cells)} cells ({len(tracks)} input(s) × {len(presets)} preset(s) × "
        f"{len(grid.points())} grid point(s)); {len(done)} already in {out}, {len(todo)} to run"
    )
    if todo:
        _run_cells(todo, tracks, digests, keys, out, sets, model, jobs, dask, say, done)
    numeric = {k: _numeric(vs) for k, vs in zip(grid.keys, grid.values, strict=True)}
    rows = [_row(c, done[c], numeric) for c in cells]
    for name in tracks:  # followed: against the longest tip path of the same input
        mine = [r for r in rows if r["input"] == name]
        for r, ok in zip(mine, followed([r["tip_path_m"] for r in mine]), strict=True):
            r["followed"] = ok
    _write_results(out, rows)
    from server.tools.sweep_report import write_report

    write_report(out, rows, grid, presets, list(tracks))
    return rows


def _read_cell(out: Path, key: str) -> dict[str, Any] | None:
    path = out / "cells" / f"{key}.json"
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        return None
    except (OSError, ValueError):  # cut short by a kill: run again
        path.unlink(missing_ok=True)
        return None


def _run_cells(todo, tracks, digests, keys, out, sets, model, jobs, dask, say, done) -> None:
    from distributed import Client, LocalCluster, as_completed

    from server.tools.sweep_worker import WarmUp, input_track, peak_rss_mb, run_cell

    if not log.isEnabledFor(logging.DEBUG):  # (the scheduler's and nannies' chatter)
        logging.getLogger("distributed").setLevel(logging.WARNING)
    cluster = None
    if dask is None:
        import dask as dask_config

        # A worker's statistical profiler samples its task's stack every 10 ms on a
        # thread of its own: with every core replaying, that thread takes a core's
        # share from the cells (measured: 2 workers at 1.77x one; without it, see bench).
        dask_config.config.set({"distributed.worker.profile.enabled": False})
        n = max(1, min(jobs or os.cpu_count() or 1, len(todo)))
        say(f"sweep: starting a local Dask cluster of {n} worker process(es)…")
        cluster = LocalCluster(
            n_workers=n,
            threads_per_worker=1,
            processes=True,
            dashboard_address=None,
            host="127.0.0.1",
        )
    try:
        client = Client(cluster if cluster is not None else dask, timeout=CONNECT_TIMEOUT)
    except OSError as exc:
        if cluster is not None:
            _closed("the local Dask cluster", lambda: cluster.close(timeout=CLOSE_TIMEOUT))
        raise TrepError(
            f"cannot reach the Dask scheduler at {dask} ({exc}); is it running? (start "
            "one: dask scheduler; and workers: dask worker ADDRESS)"
        ) from None
    try:
        if cluster is not None:
            client.wait_for_workers(len(cluster.workers), timeout=120)
        client.register_plugin(WarmUp())  # (each worker's library loaded before it returns)
        # Each input is a task of its own (its compacted rows in the graph once), not
        # scattered data: a result the scheduler loses with its worker is computed again,
        # where scattered data would be gone and fail every cell that needs it.
        shipped = {
            name: client.submit(input_track, compact(t), key=f"input-{digests[name]}", pure=False)
            for name, t in tracks.items()
        }
        futures = {}
        t_start = time.perf_counter()
        for c in todo:
            cell_sets = [*sets, *(f"{k}={v}" for k, v in c.point)]
            fut = client.submit(
                run_cell,
                shipped[c.input],
                c.preset,
                cell_sets,
                model,
                key=f"cell-{keys[c]}",
                pure=False,
                retries=2,
            )
            futures[fut] = c
        n_done = 0
        for fut in as_completed(futures):
            c = futures[fut]
            try:
                result = fut.result()
            except Exception as exc:  # a cell's own error (the cells done so far are kept)
                raise TrepError(
                    f"the cell {c.input} {c.preset} {_point_text(c.point)} failed "
                    f"({type(exc).__name__}: {exc}); the {n_done} cells done are "
                    "kept: run the same sweep again to resume"
                ) from None
            _write_atomic(out / "cells" / f"{keys[c]}.json", json.dumps(result) + "\n")
            done[c] = result
            n_done += 1
            elapsed = time.perf_counter() - t_start
            eta = elapsed / n_done * (len(todo) - n_done)
            say(
                f"sweep: {n_done}/{len(todo)} cells, {100 * n_done // len(todo)} %, "
                f"ETA {_clock(eta)} ({c.input} {c.preset} {_point_text(c.point)})"
            )
        # throughput once the workers are up and warm: what `trep bench` compares
        timing = {
            "cells": len(todo),
            "cells_s": time.perf_counter() - t_start,
            "workers": len(client.scheduler_info()["workers"]),
            "worker_peak_rss_mb": client.run(peak_rss_mb),
        }
        _write_atomic(out / "timing.json", json.dumps(timing) + "\n")
    finally:  # (the cells are written by now: a close that hangs must not keep the sweep)
        _closed("the Dask client", lambda: client.close(timeout=CLOSE_TIMEOUT))
        if cluster is not None:
            _closed("the local Dask cluster", lambda: cluster.close(timeout=CLOSE_TIMEOUT))


def _closed(what: str, close: Callable[[], Any]) -> None:
    try:
        close()
    except Exception as exc:  # (a timeout's type differs between distributed's versions)
        log.warning(
            "sweep: %s did not close within %.0f s (%s: %s); its processes end with this one",
            what,
            CLOSE_TIMEOUT,
            type(exc).__name__,
            exc,
        )


def _clock(s: float) -> str:
    m, s = divmod(round(s), 60)
    return f"{m}m{s:02d}s" if m else f"{s}s"


def _point_text(point: tuple[tuple[str, str], ...]) -> str:
    return " ".join(f"{k}={v}" for k, v in point) or "(no grid)"


def _row(c: Cell, result: dict[str, Any], numeric: dict[str, bool]) -> dict[str, Any]:
    """A cell's row: its input, preset and grid values (a number where every value of its
    key is one), then its figures; `followed` is set by the caller, against the input's
    longest tip path."""
    row: dict[str, Any] = {"input": c.input, "preset": c.preset}
    row.update({k: float(v) if numeric[k] else v for k, v in c.point})
    for name in (*FIGURES, "settled", "last_release_s"):
        if name not in ("wall_s", "followed"):
            row[name] = result[name]
    row["followed"] = True
    row["wall_s"] = result["wall_s"]
    row["worker"] = result["worker"]
    return row


def _numeric(values: Sequence[str]) -> bool:
    try:
        [float(v) for v in values]
    except ValueError:
        return False
    return True


def _write_results(out: Path, rows: list[dict[str, Any]]) -> None:
    import polars as pl

    frame = pl.DataFrame(rows, infer_schema_length=None)
    tmp = out / ".results.parquet.part"
    frame.write_parquet(tmp)
    os.replace(tmp, out / "results.parquet")
