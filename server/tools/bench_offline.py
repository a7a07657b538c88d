"""The offline benchmarks of `trep bench` (SPEC §9): whole `trep` processes timed side by
side in one run: replay (every preset, and sc beside MuJoCo's own step), compare
(against its single replays) and sweep (2 local workers against 1)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from server.errors import TrepError

Progress = Callable[[str], None]


def _trep(*args: str) -> float:
    """Wall seconds of one whole `trep` process (it must succeed)."""
    trep = shutil.which("trep") or str(Path(sys.executable).with_name("trep"))
    t0 = time.perf_counter()
    proc = subprocess.run([trep, *args], capture_output=True, text=True, check=False)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise TrepError(f"trep {' '.join(args)} failed: {proc.stderr.strip()[-400:]}")
    return wall


def bench_replay(
    minutes: float, runs: int, progress: Progress, mujoco_step_us: Callable[[int], float]
) -> dict[str, Any]:
    """`trep replay` of a `minutes` input as whole processes (warm cache), beside a
    1-s input (what a process costs whatever its length: start-up, exit) and MuJoCo
    stepping the same model alone for as many ticks, in the same run."""
    from server.control.modes import PRESETS_2
    from server.inputfile import write_input_csv
    from server.tools.inputs import long_track

    with tempfile.TemporaryDirectory(prefix="trep-bench-") as tmp:
        track, short = long_track(minutes), long_track(1.0 / 60.0)
        src, src1 = Path(tmp) / "input.csv", Path(tmp) / "short.csv"
        out = Path(tmp) / "out.csv"
        write_input_csv(src, track)
        write_input_csv(src1, short)
        walls, fixed, mj = [], [], []
        each = {}  # the slowest preset's speed: one whole process each, beside the sc runs
        for name in PRESETS_2:
            if name != "sc":
                progress(f"replay: {name}, whole process")
                each[name] = _trep("replay", str(src), "--preset", name, "--out", str(out), "-q")
                out.unlink()
        for k in range(runs):
            progress(f"replay: run {k + 1}/{runs}, whole process")
            # Each run writes a new file: replacing the last run's 150 MB output costs
            # ~50 ms of the file system's own (freeing its blocks), not the replay's.
            out.unlink(missing_ok=True)
            walls.append(_trep("replay", str(src), "--preset", "sc", "--out", str(out), "-q"))
            out.unlink()
            fixed.append(_trep("replay", str(src1), "--preset", "sc", "--out", str(out), "-q"))
            mj.append(mujoco_step_us(round(track.duration * 1000)))
    wall, wall1 = float(np.median(walls)), float(np.median(fixed))
    step_us = float(np.median(mj))
    mujoco_rtf = 1e6 / (step_us * 1000.0)
    extra = wall - wall1  # (on a short --replay-minutes, lost in the runs' scatter)
    marginal = (track.duration - short.duration) / extra if extra > 0 else float("nan")
    each["sc"] = wall
    slowest = max(each, key=each.__getitem__)
    return {
        "replay_rtf": track.duration / wall,
        "replay_rtf_min": track.duration / each[slowest],
        "replay_rtf_min_preset": slowest,
        "replay_rtf_presets": {k: track.duration / v for k, v in each.items()},
        "replay_min_vs_mujoco": track.duration / each[slowest] / mujoco_rtf,
        "replay_sim_s": track.duration,
        "replay_wall_s": wall,
        "replay_wall_s_runs": walls,
        "replay_fixed_s": wall1,  # a whole process on 1 s of input
        "replay_marginal_rtf": marginal,  # each further sim second, start-up aside
        "mujoco_step_us": step_us,
        "mujoco_rtf": mujoco_rtf,
        "replay_vs_mujoco": track.duration / wall / mujoco_rtf,
    }


def bench_compare(minutes: float, progress: Progress) -> dict[str, Any]:
    """compare_speedup: every preset of the default model, the sum of their single
    `trep replay` processes over one `trep compare --presets all` on this machine's CPUs."""
    from server.control.modes import PRESETS_2 as PRESETS
    from server.inputfile import write_input_csv
    from server.tools.inputs import long_track

    with tempfile.TemporaryDirectory(prefix="trep-bench-") as tmp:
        src = Path(tmp) / "input.csv"
        write_input_csv(src, long_track(minutes, seed=2))
        singles = {}
        for name in PRESETS:
            progress(f"compare: single replay {len(singles) + 1}/{len(PRESETS)} ({name})")
            singles[name] = _trep(
                "replay", str(src), "--preset", name, "--out", str(Path(tmp) / f"{name}.csv"), "-q"
            )
        progress("compare: trep compare --presets all")
        wall = _trep("compare", str(src), "--presets", "all", "--out", str(Path(tmp) / "cmp"), "-q")
    total = sum(singles.values())
    return {
        "compare_speedup": total / wall,
        "compare_wall_s": wall,
        "compare_singles_wall_s": total,
        "compare_input_s": minutes * 60.0,
        "compare_jobs": os.cpu_count(),
    }


def bench_sweep(minutes: float, progress: Progress) -> dict[str, Any]:
    """sweep_speedup: the cells per second of one `trep sweep` (every preset × 2 gains)
    on 2 local workers over 1, counted once its workers are up and warm (the sweep's
    timing.json): what more workers buy, a cluster's start aside."""
    from server.inputfile import write_input_csv
    from server.tools.inputs import long_track

    rates, starts, peak = {}, {}, 0.0
    with tempfile.TemporaryDirectory(prefix="trep-bench-") as tmp:
        src = Path(tmp) / "input.csv"
        write_input_csv(src, long_track(minutes, seed=4))
        for jobs in (1, 2):
            progress(f"sweep: all presets × 2 gains on {jobs} local worker(s)")
            out = Path(tmp) / f"jobs{jobs}"
            wall = _trep(
                "sweep",
                str(src),
                "--presets",
                "all",
                "--grid",
                "vs.gain=15,25",
                "--out",
                str(out),
                "--jobs",
                str(jobs),
                "-q",
            )
            timing = json.loads((out / "timing.json").read_text())
            rates[jobs] = timing["cells"] / timing["cells_s"]
            peak = max(timing["worker_peak_rss_mb"].values())
            starts[jobs] = wall - timing["cells_s"]
    return {
        "sweep_speedup": rates[2] / rates[1],
        "sweep_cells_per_s": rates,
        "sweep_start_s": starts,  # the process, its cluster and the report around the cells
        "sweep_input_s": minutes * 60.0,
        "sweep_worker_peak_rss_mb": peak,  # the 2-worker run's largest worker
    }
