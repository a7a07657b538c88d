"""`trep replay`, `compare` and `sweep`: operator input through presets, headless (SPEC §8.1)."""

from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

from server.cli.common import add_input_options, progress_printer, read_track, sets_of
from server.errors import TrepError

log = logging.getLogger("trep")


def cmd_replay(args: argparse.Namespace) -> int:
    from server.control.modelcheck import check_model
    from server.recording.as_csv import StateCsvWriter
    from server.tools.replay import make_config, stream_replay

    sets = sets_of(args)
    apply = args.events == "apply"
    cfg = make_config(args.preset, sets)  # (no preset: the model's default, for the check)
    check_model(cfg.sim.model_path)
    track = read_track(Path(args.input), cfg.sim.control_dt)
    if track.start_config is None and args.preset is None:
        raise TrepError(
            f"{args.input} is operator input alone: name the modes to replay it with, --preset NAME"
        )
    if track.start_config is not None and (apply or args.preset is None):
        cfg = make_config(args.preset, sets, start=track.start_config)  # its own, then --preset
    if apply and track.start_config is not None:
        log.info(
            "replaying the recording's session: its modes from the start, and %d "
            "mode changes, e-stops and resets at their ticks (--events ignore: input "
            "alone)",
            len(track.events),
        )
    out = Path(args.out)
    if not out.parent.is_dir():
        raise TrepError(f"output folder {out.parent} does not exist")
    t0 = time.perf_counter()
    writer = StateCsvWriter(out, cfg.links_u).start()
    try:
        rows = stream_replay(
            track,
            cfg,
            writer,
            None if args.quiet else progress_printer("replay"),
            events=apply,
            overrides=sets,
        )
        t_sim = time.perf_counter() - t0
        writer.finish()
    except BaseException:
        writer.abort()
        raise
    t_all = time.perf_counter() - t0
    log.info(
        "replayed %.1f s of input in %.2f s (%.0fx real time; %.2f s simulating), %d rows -> %s",
        track.duration,
        t_all,
        track.duration / t_all,
        t_sim,
        rows,
        out,
    )
    return 0


def cmd_compare(args: argparse.Namespace) -> int:
    from server.control.modelcheck import check_model
    from server.tools.compare import parse_presets, prepare_out, run_compare
    from server.tools.replay import make_config

    if args.jobs is not None and args.jobs < 1:
        raise TrepError(f"--jobs must be at least 1, got {args.jobs}")
    sets = sets_of(args)
    presets = parse_presets(args.presets, make_config(None, sets).links_u)
    cfg = make_config(presets[0], sets)
    check_model(cfg.sim.model_path)
    track = read_track(Path(args.input), cfg.sim.control_dt)
    out = Path(args.out)
    prepare_out(out, args.force)
    t0 = time.perf_counter()
    say = None if args.quiet else (lambda m: print(m, file=sys.stderr, flush=True))
    run_compare(track, presets, out, sets, args.jobs, say)
    log.info(
        "compared %d presets in %.1f s: %s (open %s)",
        len(presets),
        time.perf_counter() - t0,
        out / "summary.json",
        out / "report.md",
    )
    return 0


def cmd_sweep(args: argparse.Namespace) -> int:
    from server.control.modelcheck import check_model
    from server.tools.compare import parse_presets
    from server.tools.replay import make_config
    from server.tools.sweep import parse_sweep_grid, run_sweep

    if args.jobs is not None and args.jobs < 1:
        raise TrepError(f"--jobs must be at least 1, got {args.jobs}")
    if len(set(args.input)) != len(args.input):
        raise TrepError("an input is named twice")
    sets = sets_of(args)
    presets = parse_presets(args.presets, make_config(None, sets).links_u)
    grid = parse_sweep_grid(args.grid or [], presets, sets)  # every key and value, before any work
    cfg = make_config(presets[0], sets)
    check_model(cfg.sim.model_path)
    tracks = {name: read_track(Path(name), cfg.sim.control_dt) for name in args.input}
    t0 = time.perf_counter()
    say = None if args.quiet else (lambda m: print(m, file=sys.stderr, flush=True))
    held = [s for s in sets if not s.startswith("sim.model_path=")]  # the model: by name
    rows = run_sweep(
        tracks, presets, grid, Path(args.out), args.model or "trep", held, args.jobs, args.dask, say
    )
    log.info(
        "swept %d cells in %.1f s: %s (open %s)",
        len(rows),
        time.perf_counter() - t0,
        Path(args.out) / "results.parquet",
        Path(args.out) / "report.html",
    )
    return 0


def cmd_score(args: argparse.Namespace) -> int:
    import json
    from pathlib import Path

    from server.recording.store import ID_RE, RecordingStore
    from server.training.score import score_recording
    from server.training.tasks import SHIPPED, load_task, load_tasks

    given = Path(args.recording)
    if ID_RE.fullmatch(given.name) and given.is_dir():  # a recording's folder
        store, rec_id = RecordingStore(given.parent), given.name
    elif ID_RE.fullmatch(args.recording):  # an id, in --recordings
        store, rec_id = RecordingStore(Path(args.recordings)), args.recording
    else:
        raise TrepError(
            f"{args.recording}: neither a recording's folder (RECORDINGS/ID) nor "
            "a recording id (with --recordings DIR)"
        )
    task = None
    if args.task is not None:
        path = Path(args.task)
        if path.suffix == ".toml" or path.exists():
            task = load_task(path)
        else:
            tasks = load_tasks(Path(args.tasks) if args.tasks else None)
            if args.task not in tasks:
                raise TrepError(
                    f"--task {args.task}: no such task in {SHIPPED}"
                    f"{' or ' + args.tasks if args.tasks else ''}; tasks: "
                    f"{', '.join(tasks)}"
                )
            task = tasks[args.task]
    print(json.dumps(score_recording(store, rec_id, task), indent=1))
    return 0


def add(sub: argparse._SubParsersAction) -> None:
    _add_replay(sub)
    _add_score(sub)
    _add_compare(sub)
    _add_sweep(sub)


def _add_sweep(sub: argparse._SubParsersAction) -> None:
    s = sub.add_parser(
        "sweep",
        help="replay inputs × presets × grid values on Dask (a parameter study)",
        description="Replay each input (operator-input CSV, recording .mcap or folder) under "
        "each preset at each point of the grid (the Cartesian product of the --grid values), "
        "one replay per cell, on a local Dask cluster or a running one (--dask); write the "
        "SPEC §8.1 figures of every cell to DIR/results.parquet and DIR/report.html. "
        "Resumable: cells already in DIR are not run again.",
    )
    s.add_argument("input", nargs="+", help="operator-input CSVs, recordings (.mcap) or folders")
    s.add_argument("--presets", required=True, metavar="LIST", help="comma-separated, or 'all'")
    s.add_argument(
        "--grid",
        action="append",
        metavar="KEY=V1,V2,...",
        help="a --set key and its values, e.g. vs.gain=10,20,30 (repeatable)",
    )
    s.add_argument(
        "--out",
        required=True,
        metavar="DIR",
        help="output folder (new, empty, or this sweep's own to resume it)",
    )
    where = s.add_mutually_exclusive_group()
    where.add_argument(
        "--jobs", type=int, metavar="N", help="local worker processes (default: CPUs)"
    )
    where.add_argument(
        "--dask",
        metavar="ADDRESS",
        help="a Dask scheduler, e.g. tcp://10.0.0.5:8786 (workers need trep-console installed)",
    )
    s.add_argument("--model", metavar="NAME|FILE", help="shipped model name or an MJCF file")
    s.add_argument(
        "--set",
        action="append",
        metavar="KEY=VALUE",
        help="a setting held in every cell (repeatable)",
    )
    s.add_argument("-q", "--quiet", action="store_true", help="no progress display")
    s.set_defaults(func=cmd_sweep)


def _add_replay(sub: argparse._SubParsersAction) -> None:
    from server.control.modes import PRESET_HELP

    r = sub.add_parser(
        "replay",
        help="replay operator input headless on the sim plant",
        description="Feed an operator-input CSV (SPEC §8.3), or the operator input of a "
        "console recording (.mcap), through a preset on "
        "the sim plant, faster than real time; write one row per control tick "
        "(SPEC §8.2).",
    )
    add_input_options(r)
    r.add_argument(
        "--preset",
        metavar="NAME",
        help="the modes at the start (required for an operator-input CSV; a recording "
        "starts with its own): " + "; ".join(f"{k}: {v}" for k, v in PRESET_HELP.items()),
    )
    r.add_argument(
        "--events",
        choices=("apply", "ignore"),
        default="apply",
        help="a recording's mode changes, e-stops and resets: applied at their ticks "
        "(default), or ignored (its operator input alone)",
    )
    r.add_argument("--out", required=True, help="output state-log CSV")
    r.set_defaults(func=cmd_replay)


def _add_compare(sub: argparse._SubParsersAction) -> None:
    c = sub.add_parser(
        "compare",
        help="replay one input under several presets in parallel and compare them",
        description="Replay an operator-input CSV or a recording (.mcap) under each preset "
        "on the sim plant, in parallel; write DIR/summary.json, DIR/report.md, plots of base "
        "deflection and tip paths, and each preset's state log DIR/<preset>.csv.",
    )
    add_input_options(c)
    c.add_argument("--presets", required=True, metavar="LIST", help="comma-separated, or 'all'")
    c.add_argument("--out", required=True, metavar="DIR", help="output folder (new or empty)")
    c.add_argument("--jobs", type=int, metavar="N", help="worker processes (default: CPUs)")
    c.add_argument("--force", action="store_true", help="write into a non-empty --out")
    c.set_defaults(func=cmd_compare)


def _add_score(sub: argparse._SubParsersAction) -> None:
    c = sub.add_parser(
        "score",
        help="the training score of a recorded attempt (SPEC §13), as JSON",
        description="Score a recorded training attempt from its recording alone: the same "
        "result the console gave live (total, completed, one key per component).",
    )
    c.add_argument(
        "recording", metavar="RECORDING", help="the recording's folder (RECORDINGS/ID), or its id"
    )
    c.add_argument(
        "--recordings",
        default="recordings",
        metavar="DIR",
        help="the recordings folder of an id (default ./recordings)",
    )
    c.add_argument(
        "--task",
        metavar="FILE|NAME",
        help="score against this task (default: the one the attempt ran)",
    )
    c.add_argument("--tasks", metavar="DIR", help="an instructor's task folder, for --task NAME")
    c.set_defaults(func=cmd_score)
