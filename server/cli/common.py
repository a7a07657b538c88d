"""What the commands share: progress, --set and --model, reading an input, results."""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from server.errors import TrepError

log = logging.getLogger("trep")


def progress_printer(label: str):
    """Progress on stderr: one updating line on a terminal, a line per quarter elsewhere."""
    tty = sys.stderr.isatty()
    step = 5 if tty else 25
    last = [-1]

    def show(k: int, n: int) -> None:
        pct = 100 * k // n
        if pct == last[0] or (pct % step and k != n):
            return
        last[0] = pct
        if tty:
            print(f"\r{label}: {pct:3d}%", end="\n" if k == n else "", file=sys.stderr, flush=True)
        else:
            print(f"{label}: {pct:3d}%", file=sys.stderr, flush=True)

    return show


def sets_of(args: argparse.Namespace) -> list[str]:
    """--set overrides, with --model as the sim's model file."""
    sets = list(args.set or [])
    if getattr(args, "model", None):
        from server.plant.sim import resolve_model

        sets.append(f"sim.model_path={resolve_model(args.model)}")
    if getattr(args, "plant_model", None):
        from server.plant.sim import check_truth, resolve_model, resolve_plant_model

        truth = resolve_plant_model(args.plant_model)
        check_truth(resolve_model(args.model or "trep"), truth)
        sets.append(f"sim.plant_model={truth}")
    return sets


def read_track(inp: Path, control_dt: float):
    """An operator-input CSV (SPEC §8.3), a console recording (.mcap), or a recording's
    own folder in a recordings folder (it holds meta.json)."""
    from server.inputfile import read_input_csv

    if inp.is_dir():
        from server.recording.store import RecordingStore
        from server.recording.track import track_from_recording

        store = RecordingStore(inp.resolve().parent)
        track, dt = track_from_recording(store, inp.name), store.meta(inp.name).control_dt
    elif inp.suffix.lower() != ".mcap":
        return read_input_csv(inp)
    else:
        from server.recording.track import track_from_mcap

        track, dt = track_from_mcap(inp)
    if abs(dt - control_dt) > 1e-9:
        raise TrepError(
            f"{inp} was recorded at a control step of {dt} s; replay it with "
            f"--set sim.control_dt={dt}"
        )
    return track


def print_result(result: dict, as_json: bool, table) -> None:
    """One JSON object on stdout (progress went to stderr), or the readable table."""
    import json

    print(json.dumps(result, default=float) if as_json else table(result))


def add_input_options(c: argparse.ArgumentParser) -> None:
    """What replay and compare share: the input, the model, --set, quiet."""
    c.add_argument(
        "input",
        help="operator-input CSV (t, ax0..ax3, b0..b16), a recording .mcap or a recording's folder",
    )
    c.add_argument("--model", metavar="NAME|FILE", help="shipped model name or an MJCF file")
    c.add_argument(
        "--plant-model",
        metavar="NAME|FILE",
        help="what the sim plant really runs "
        "while the controllers believe --model: testbed-like or an MJCF file",
    )
    c.add_argument(
        "--set",
        action="append",
        metavar="KEY=VALUE",
        help="override a setting, e.g. sc.b_mode=tracking (repeatable)",
    )
    c.add_argument("-q", "--quiet", action="store_true", help="no progress display")
