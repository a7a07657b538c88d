"""`trep identify` and `trep calibrate` (SPEC §14): the model fitted to the robot."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

from server.errors import TrepError

log = logging.getLogger("trep")


def _say(quiet: bool):
    return None if quiet else (lambda m: print(m, file=sys.stderr, flush=True))


def _identify(
    records: list[Path],
    out: Path,
    model: str | None,
    calibration: str | None,
    fit: str | None,
    quiet: bool,
) -> dict:
    from server.identify.data import load
    from server.identify.fit import identify
    from server.identify.params import parse_fit
    from server.identify.write import write_all
    from server.plant.calibration import load_calibration, resolve_calibration
    from server.plant.sim import resolve_model

    names = parse_fit(fit)
    model_path = resolve_model(model or "trep")
    cal = load_calibration(resolve_calibration(calibration or "default"))
    measured = [load(p) for p in records]
    result = identify(measured, model_path, cal, names, progress=_say(quiet))
    write_all(out, result, model_path, cal)
    log.info(
        "identified %d parameters from %d recordings (%.0f s of data) in %.1f s -> %s",
        len(names),
        len(measured),
        sum(m.duration for m in measured),
        result.seconds,
        out,
    )
    return result.as_json()


def cmd_identify(args: argparse.Namespace) -> int:
    doc = _identify(
        [Path(r) for r in args.recordings],
        Path(args.out),
        args.model,
        args.calibration,
        args.fit,
        args.quiet,
    )
    print(json.dumps(doc))
    return 0


def cmd_calibrate(args: argparse.Namespace) -> int:
    from server.identify.excitation import PRESET, SETTINGS, excitation
    from server.recording.as_csv import StateCsvWriter
    from server.tools.replay import make_config, stream_replay

    if args.plant != "sim":
        raise TrepError(
            "trep calibrate --plant hardware: run it from the console's page "
            "(Calibrate), which drives the testbed through its control process"
        )
    out = Path(args.out)
    from server.identify.excitation import MAX_S, MIN_S

    if not MIN_S <= args.duration <= MAX_S:
        raise TrepError(f"--duration: a calibration run lasts {MIN_S:.0f} to {MAX_S:.0f} s")
    try:
        track = excitation(args.duration)
    except ValueError as exc:
        raise TrepError(f"--duration: {exc}") from None
    sets = list(SETTINGS)
    if args.plant_model:
        from server.plant.sim import check_truth, resolve_model, resolve_plant_model

        truth = resolve_plant_model(args.plant_model)
        check_truth(resolve_model(args.model or "trep"), truth)
        sets.append(f"sim.plant_model={truth}")
    if args.model:
        from server.plant.sim import resolve_model

        sets.append(f"sim.model_path={resolve_model(args.model)}")
    sets.append(f"sim.seed={args.seed}")
    cfg = make_config(PRESET, sets)
    if not out.resolve().parent.is_dir():
        raise TrepError(f"--out {out}: its folder does not exist")
    out.mkdir(exist_ok=True)
    run_csv = out / "calibration-run.csv"
    say = _say(args.quiet)
    if say:
        say(f"calibrate: a {args.duration:.0f} s excitation through the loop (sim plant)")
    writer = StateCsvWriter(run_csv, cfg.links_u).start()
    try:
        stream_replay(track, cfg, writer, None, events=False)
        writer.finish()
    except BaseException:
        writer.abort()
        raise
    doc = _identify([run_csv], out, args.model, None, args.fit, args.quiet)
    print(json.dumps({**doc, "recording": str(run_csv)}))
    return 0


def add(sub: argparse._SubParsersAction) -> None:
    from server.identify.params import PARAMS

    i = sub.add_parser(
        "identify",
        help="fit the model to recordings of the robot (mujoco.sysid)",
        description="Identify the testbed (SPEC §14): each recording's servo commands drive "
        "the model, its encoders and gauge are held against it; prints one JSON object and "
        "writes DIR/model.xml, DIR/calibration.toml and DIR/report.html.",
    )
    i.add_argument(
        "recordings",
        nargs="+",
        metavar="RECORDING",
        help="a recording's folder, its .mcap, or a §8.2 .csv",
    )
    i.add_argument("--out", required=True, metavar="DIR")
    i.add_argument("--model", help="the model believed: trep (default) or an MJCF file")
    i.add_argument(
        "--calibration",
        help="the host's calibration the recordings were made with (default: the shipped one)",
    )
    i.add_argument(
        "--fit",
        metavar="NAME,...",
        help=f"the parameters to fit (default: all but base.mass); known: {', '.join(PARAMS)}",
    )
    i.add_argument("-q", "--quiet", action="store_true", help="no progress on stderr")
    i.set_defaults(func=cmd_identify)

    c = sub.add_parser(
        "calibrate",
        help="a calibration run (scripted excitation through the loop), then identify",
        description="Drive the scripted excitation of SPEC §14 through the control loop "
        "with every guard, record it, identify on it.",
    )
    c.add_argument("--plant", choices=("sim", "hardware"), default="sim")
    c.add_argument("--model", help="the model believed (default trep)")
    c.add_argument("--plant-model", help="what the sim plant really runs: testbed-like or a file")
    c.add_argument("--duration", type=float, default=90.0, help="seconds, 60 to 120 (default 90)")
    c.add_argument("--fit", metavar="NAME,...")
    c.add_argument("--seed", type=int, default=0, help="the sim's sensor noise")
    c.add_argument("--out", required=True, metavar="DIR")
    c.add_argument("-q", "--quiet", action="store_true")
    c.set_defaults(func=cmd_calibrate)
