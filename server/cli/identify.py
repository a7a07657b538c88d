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
    command_lag: int | None = None,
) -> dict:
    from dataclasses import replace

    from server.identify.data import MAX_LAG, load
    from server.identify.fit import identify
    from server.identify.params import default_fit, parse_fit
    from server.identify.write import write_all
    from server.plant.calibration import load_calibration, resolve_calibration
    from server.plant.sim import resolve_model

    asked = parse_fit(fit) if fit is not None else None
    cal = load_calibration(resolve_calibration(calibration or "default"))
    measured = [load(p) for p in records]
    # (the model of the arm recorded, unless named: the redundant one has a joint u3)
    model_path = resolve_model(model or ("redundant" if "u3" in measured[0].joints else "trep"))
    if command_lag is not None:  # (an MCAP or a replay's CSV does not say; a recording does)
        if not 0 <= command_lag <= MAX_LAG:
            raise TrepError(f"--command-lag {command_lag}: 0 to {MAX_LAG} ticks")
        measured = [replace(m, lag=command_lag) for m in measured]
    names = asked or default_fit(measured[0].joints)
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
        args.command_lag,
    )
    print(json.dumps(doc))
    return 0


def cmd_calibrate(args: argparse.Namespace) -> int:
    from server.identify.excitation import MAX_S, MIN_S, PRESETS, SETTINGS, excitation
    from server.plant.sim import check_truth, model_links, resolve_model, resolve_plant_model
    from server.recording.as_csv import StateCsvWriter
    from server.tools.replay import make_config, stream_replay

    out = Path(args.out)
    if not MIN_S <= args.duration <= MAX_S:
        raise TrepError(f"--duration: a calibration run lasts {MIN_S:.0f} to {MAX_S:.0f} s")
    if args.plant == "hardware":
        return _calibrate_through_a_console(args, out)
    if args.io:
        raise TrepError("--io: the I/O box is the hardware plant's (--plant hardware)")
    try:
        track = excitation(args.duration)
    except ValueError as exc:
        raise TrepError(f"--duration: {exc}") from None
    model = resolve_model(args.model or "trep")
    sets = [*SETTINGS, f"sim.model_path={model}", f"sim.seed={args.seed}"]
    if args.plant_model:
        truth = resolve_plant_model(args.plant_model)
        check_truth(model, truth)
        sets.append(f"sim.plant_model={truth}")
    cfg = make_config(PRESETS[model_links(model)], sets)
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


def _calibrate_through_a_console(args: argparse.Namespace, out: Path) -> int:
    """The testbed's calibration run: a console of this command's own on the hardware
    plant (its control process, the loop's every guard, the recording) asked for the
    run and the fit as the page asks (POST /api/calibration), its files kept in --out."""
    import shutil
    import time
    import urllib.error

    from server.tools.launch import LocalConsole

    if not args.io:
        raise TrepError("--plant hardware needs --io HOST:PORT, the testbed's I/O box")
    if args.plant_model:
        raise TrepError("--plant-model: on the hardware plant the robot itself is the truth")
    if args.fit:
        raise TrepError(
            "--fit: the testbed's run fits the default parameters; for others run "
            "trep identify DIR/calibration-run.csv --fit ... after it"
        )
    if not out.resolve().parent.is_dir():
        raise TrepError(f"--out {out}: its folder does not exist")
    serve = ["--plant", "hardware", "--io", args.io]
    serve += ["--calibration", args.calibration] if args.calibration else []
    serve += ["--model", args.model] if args.model else []
    say = _say(args.quiet) or (lambda _m: None)
    env = {"TREP_CALIBRATION_S": str(args.duration)}
    with LocalConsole(args.duration + 1200, *serve, env=env) as console:
        say(
            f"calibrate: {args.duration:.0f} s of excitation through the loop (hardware "
            f"plant, {args.io}); its console, with its e-stop, is {console.url}/"
        )
        try:
            console.send("POST", "/api/calibration", {"action": "start"})
        except urllib.error.HTTPError as exc:
            raise TrepError(f"the calibration did not start: {_reason(exc)}") from None
        shown = ("", -1)
        try:
            while (st := console.get("/api/calibration", 10.0))["state"] in ("running", "fitting"):
                now = (st["state"], int(st["progress"] * 10))  # (a line each tenth)
                if now != shown:
                    say(f"calibrate: {st['state']} {st['progress']:.0%}")
                    shown = now
                time.sleep(0.5)
        except KeyboardInterrupt:
            console.send("POST", "/api/calibration", {"action": "abort"})
            raise
        out.mkdir(exist_ok=True)
        run_csv = out / "calibration-run.csv"
        if st["recording"]:
            console.download(f"/api/recordings/{st['recording']}.csv", run_csv)
        if st["state"] != "done":
            kept = f"; its recording is kept as {run_csv}" if st["recording"] else ""
            raise TrepError(f"the calibration {st['state']}: {st['reason']}{kept}")
        for name in ("model.xml", "calibration.toml", "report.html"):
            shutil.copyfile(Path(st["folder"]) / name, out / name)
    print(json.dumps({**st["result"], "recording": str(run_csv)}))
    return 0


def _reason(exc: Exception) -> str:
    try:
        return json.loads(exc.read())["detail"]  # type: ignore[attr-defined]
    except (ValueError, KeyError, AttributeError, OSError):
        return str(exc)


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
    i.add_argument(
        "--command-lag",
        type=int,
        metavar="TICKS",
        help="ticks from a row's read to the step its command drove, for a .csv or .mcap "
        "(a recording's folder says: 0 on the sim, 1 through an I/O box)",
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
    c.add_argument("--io", help="HOST:PORT of the I/O box (hardware plant)")
    c.add_argument("--calibration", help="the testbed calibration TOML the host believes")
    c.add_argument("--model", help="the model believed (default trep)")
    c.add_argument("--plant-model", help="what the sim plant really runs: testbed-like or a file")
    c.add_argument("--duration", type=float, default=90.0, help="seconds, 60 to 120 (default 90)")
    c.add_argument("--fit", metavar="NAME,...")
    c.add_argument("--seed", type=int, default=0, help="the sim's sensor noise")
    c.add_argument("--out", required=True, metavar="DIR")
    c.add_argument("-q", "--quiet", action="store_true")
    c.set_defaults(func=cmd_calibrate)
