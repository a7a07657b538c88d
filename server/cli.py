"""The `trep` command line (SPEC §8.1)."""

from __future__ import annotations

import argparse
import gc
import logging
import sys
import time
from pathlib import Path

from server.errors import TrepError, problems

log = logging.getLogger("trep")


def _progress_printer(label: str):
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


def _sets(args: argparse.Namespace) -> list[str]:
    """--set overrides, with --model as the sim's model file."""
    sets = list(args.set or [])
    if getattr(args, "model", None):
        from server.plant.sim import resolve_model

        sets.append(f"sim.model_path={resolve_model(args.model)}")
    return sets


def _read_track(inp: Path, control_dt: float):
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


def cmd_replay(args: argparse.Namespace) -> int:
    from server.control.modelcheck import check_model
    from server.recording.as_csv import StateCsvWriter
    from server.tools.replay import make_config, stream_replay

    sets = _sets(args)
    apply = args.events == "apply"
    cfg = make_config(args.preset, sets)  # (no preset: the model's default, for the check)
    check_model(cfg.sim.model_path)
    track = _read_track(Path(args.input), cfg.sim.control_dt)
    if track.start_config is None and args.preset is None:
        raise TrepError(
            f"{args.input} is operator input alone: name the modes to replay it with, --preset NAME"
        )
    if track.start_config is not None and (apply or args.preset is None):
        cfg = make_config(args.preset, sets, start=track.start_config)  # its own, then --preset
    if apply and track.start_config is not None:
        log.info("replaying the recording's session: its modes from the start, and %d "
                 "mode changes, e-stops and resets at their ticks (--events ignore: input "
                 "alone)", len(track.events))  # fmt: skip
    out = Path(args.out)
    if not out.parent.is_dir():
        raise TrepError(f"output folder {out.parent} does not exist")
    t0 = time.perf_counter()
    writer = StateCsvWriter(out, cfg.links_u).start()
    try:
        rows = stream_replay(
            track, cfg, writer, None if args.quiet else _progress_printer("replay"),
            events=apply, overrides=sets,
        )  # fmt: skip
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
    sets = _sets(args)
    presets = parse_presets(args.presets, make_config(None, sets).links_u)
    cfg = make_config(presets[0], sets)
    check_model(cfg.sim.model_path)
    track = _read_track(Path(args.input), cfg.sim.control_dt)
    out = Path(args.out)
    prepare_out(out, args.force)
    t0 = time.perf_counter()
    say = None if args.quiet else (lambda m: print(m, file=sys.stderr, flush=True))
    run_compare(track, presets, out, sets, args.jobs, say)
    log.info(
        "compared %d presets in %.1f s: %s (open %s)",
        len(presets), time.perf_counter() - t0, out / "summary.json", out / "report.md",
    )  # fmt: skip
    return 0


def cmd_serve(args: argparse.Namespace) -> int:
    from pydantic import ValidationError

    from server.console.settings import Settings

    given = {
        k: v
        for k, v in {
            "host": args.host,
            "port": args.port,
            "plant": args.plant,
            "io": args.io,
            "calibration": args.calibration,
            "model": args.model,
            "token": args.token,
            "recordings": args.recordings,
            "viser_port": args.viser_port,
            "preset": args.preset,
            "keep_gb": args.keep_gb,
            "foxglove": args.foxglove,
            "tls_cert": args.tls_cert,
            "tls_key": args.tls_key,
            "insecure_http": args.insecure_http or None,
        }.items()
        if v is not None
    }
    try:
        settings = Settings(**given)
    except ValidationError as exc:
        raise TrepError(f"bad configuration: {problems(exc)}") from None
    import uvicorn

    from server.console.app import create_app
    from server.control.tick import warm_up

    warm_up()  # a first run builds the tick here, with a word, not in the control process

    url = f"{settings.scheme}://{settings.host}:{settings.port}/"
    print(f"TREP console: open {url} in a browser (Ctrl-C to stop)", file=sys.stderr, flush=True)
    if settings.insecure:
        log.warning("serving %s over plain HTTP (--insecure-http): the token and cookie "
                    "cross the network in clear, and browsers give the Gamepad API only to "
                    "secure pages", settings.host)  # fmt: skip
    tls = {}
    if settings.tls:
        tls = {"ssl_certfile": str(settings.tls_cert), "ssl_keyfile": str(settings.tls_key)}
    uvicorn.run(
        create_app(settings),
        host=settings.host,
        port=settings.port,
        log_level="info",
        ws_max_size=settings.max_message_bytes * 4,
        **tls,
    )
    return 0


def cmd_emulator(args: argparse.Namespace) -> int:
    import gc
    import signal
    import threading

    from pydantic import ValidationError

    from server.plant.emulator import EmulatorConfig, IOBoxEmulator
    from server.plant.sim import SimConfig

    given = {
        "listen": args.listen,
        "loss": args.loss,
        "delay_ms": args.delay_ms,
        "dead_after_s": args.dead_after,
        "seed": args.seed,
        "sim": SimConfig(seed=args.seed),
    }
    if args.calibration:
        given["calibration"] = Path(args.calibration)
    try:
        cfg = EmulatorConfig(**given)
    except ValidationError as exc:
        raise TrepError(f"bad emulator option: {problems(exc)}") from None
    try:
        box = IOBoxEmulator(cfg)
    except ValueError as exc:
        raise TrepError(f"--listen {args.listen}: {exc}") from None
    except OSError as exc:
        raise TrepError(f"cannot listen on {args.listen}: {exc.strerror}") from None
    done = threading.Event()
    # Like the control loop: the box's per-tick garbage is freed by reference counting;
    # the cyclic collector would only add pauses of tens of ms (a silent box to the host).
    gc.collect()
    gc.freeze()
    gc.disable()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: done.set())
    box.start()
    host, port = box.address
    print(
        f"TREP I/O-box emulator on udp {host}:{port} (Ctrl-C to stop); run: "
        f"trep serve --plant hardware --io {host}:{port}",
        file=sys.stderr,
        flush=True,
    )
    done.wait()
    box.stop()
    log.info("emulator stopped: %d commands in, %d status out, %d bad", box.rx, box.tx, box.bad)
    return 0


def _print_result(result: dict, as_json: bool, table) -> None:
    """One JSON object on stdout (progress went to stderr), or the readable table."""
    import json

    print(json.dumps(result, default=float) if as_json else table(result))


def cmd_bench(args: argparse.Namespace) -> int:

    from server.tools.bench import format_table, run_bench

    if args.seconds < 3 or args.replay_minutes <= 0 or args.compare_minutes <= 0:
        raise TrepError(
            "--seconds must be at least 3, --replay-minutes and --compare-minutes positive"
        )
    if args.replay_runs < 1:
        raise TrepError("--replay-runs must be at least 1")
    result = run_bench(
        args.seconds,
        args.replay_minutes,
        lambda m: print(f"bench: {m}", file=sys.stderr, flush=True),
        args.compare_minutes,
        args.replay_runs,
    )
    _print_result(result, args.json, format_table)
    return 0


def cmd_soak(args: argparse.Namespace) -> int:

    from server.tools.soak import format_report, run_soak

    if not 0.25 <= args.minutes <= 24 * 60 or not 0 <= args.viewers <= 50:
        raise TrepError("--minutes must be 0.25 to 1440 and --viewers 0 to 50")
    result = run_soak(
        args.minutes * 60,
        args.viewers,
        lambda m: print(m, file=sys.stderr, flush=True),
    )
    _print_result(result, args.json, format_report)
    return 0 if result["passed"] else 1


def cmd_experiments(args: argparse.Namespace) -> int:
    from server.tools.experiments import run_experiments

    out = Path(args.out)
    t0 = time.perf_counter()
    if args.model not in ("trep", "redundant"):
        raise TrepError(f"--model {args.model}: the experiments know 'trep' and 'redundant'")
    report = run_experiments(out, lambda msg: print(msg, file=sys.stderr, flush=True), args.model)
    log.info(
        "experiments done in %.0f s: figures and report in %s (open %s)",
        time.perf_counter() - t0,
        out,
        report,
    )
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="trep", description="TREP operator console")
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = p.add_subparsers(dest="command", required=True)
    _add_replay(sub)
    _add_compare(sub)
    _add_serve(sub)
    _add_emulator(sub)
    _add_bench(sub)
    _add_soak(sub)
    _add_experiments(sub)
    return p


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
    _add_input_options(r)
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


def _add_input_options(c: argparse.ArgumentParser) -> None:
    """What replay and compare share: the input, the model, --set, quiet."""
    c.add_argument(
        "input",
        help="operator-input CSV (t, ax0..ax3, b0..b16), a recording .mcap or a recording's folder",
    )
    c.add_argument("--model", metavar="NAME|FILE", help="shipped model name or an MJCF file")
    c.add_argument(
        "--set",
        action="append",
        metavar="KEY=VALUE",
        help="override a setting, e.g. sc.b_mode=tracking (repeatable)",
    )
    c.add_argument("-q", "--quiet", action="store_true", help="no progress display")


def _add_compare(sub: argparse._SubParsersAction) -> None:
    c = sub.add_parser(
        "compare",
        help="replay one input under several presets in parallel and compare them",
        description="Replay an operator-input CSV or a recording (.mcap) under each preset "
        "on the sim plant, in parallel; write DIR/summary.json, DIR/report.md, plots of base "
        "deflection and tip paths, and each preset's state log DIR/<preset>.csv.",
    )
    _add_input_options(c)
    c.add_argument("--presets", required=True, metavar="LIST", help="comma-separated, or 'all'")
    c.add_argument("--out", required=True, metavar="DIR", help="output folder (new or empty)")
    c.add_argument("--jobs", type=int, metavar="N", help="worker processes (default: CPUs)")
    c.add_argument("--force", action="store_true", help="write into a non-empty --out")
    c.set_defaults(func=cmd_compare)


def _add_serve(sub: argparse._SubParsersAction) -> None:
    s = sub.add_parser(
        "serve",
        help="run the operator console",
        description="Run the console: control process, HTTP/websocket server "
        "and 3D view.  Open http://HOST:PORT/ in a browser.",
    )
    s.add_argument("--host", help="listen address (default 127.0.0.1; others need a token)")
    s.add_argument("--port", type=int, help="HTTP port (default 8000)")
    s.add_argument("--plant", help="sim (default) or hardware")
    s.add_argument("--io", help="HOST:PORT of the I/O box (hardware plant)")
    s.add_argument("--calibration", help="testbed calibration TOML (hardware plant)")
    s.add_argument("--model", help="the sim plant's model: trep (default), redundant (a 3-link "
                   "upper arm, SPEC §2.6) or an MJCF file")  # fmt: skip
    s.add_argument("--token", help="operator token (or TREP_TOKEN)")
    s.add_argument("--recordings", help="recordings folder (default ./recordings)")
    s.add_argument("--viser-port", type=int, help="3D view port on 127.0.0.1 (default 8081)")
    s.add_argument("--preset", help="preset at start (default sc; redundant-reactionless "
                   "on the redundant model)")  # fmt: skip
    s.add_argument(
        "--keep-gb",
        type=float,
        help="recordings kept on disk, GB (default 20): beyond it the oldest finished "
        "ones not marked keep are deleted",
    )
    s.add_argument(
        "--foxglove",
        metavar="[HOST:]PORT",
        help="also serve the live session to the Foxglove app (foxglove-sdk WebSocket server, "
        "loopback by default): /state, /tf, /scene, /events",
    )
    s.add_argument("--tls-cert", help="PEM certificate: serve HTTPS and WSS on the same port")
    s.add_argument("--tls-key", help="PEM private key of --tls-cert")
    s.add_argument(
        "--insecure-http",
        action="store_true",
        help="allow a non-loopback --host without TLS (the token crosses in clear; "
        "browsers give no gamepad to a page on plain HTTP)",
    )
    s.set_defaults(func=cmd_serve)


def _add_emulator(sub: argparse._SubParsersAction) -> None:
    m = sub.add_parser(
        "emulator",
        help="play the testbed's I/O box (the sim behind the UDP protocol)",
        description="Emulate the TREP I/O box: the MuJoCo plant behind the UDP protocol "
        "(docs/hardware-protocol.md), with its watchdog; run `trep serve --plant hardware "
        "--io HOST:PORT` against it.  Faults can be injected.",
    )
    m.add_argument("--listen", required=True, help="HOST:PORT to listen on, e.g. 127.0.0.1:5005")
    m.add_argument("--calibration", help="calibration TOML (default: the shipped one)")
    m.add_argument("--loss", type=float, default=0.0, help="packet loss probability, each way")
    m.add_argument("--delay-ms", type=float, default=0.0, help="extra delay on status packets")
    m.add_argument("--dead-after", type=float, help="go silent after this many seconds")
    m.add_argument("--seed", type=int, default=0, help="seed of the loss and sensor noise")
    m.set_defaults(func=cmd_emulator)


def _add_bench(sub: argparse._SubParsersAction) -> None:
    b = sub.add_parser(
        "bench",
        help="measure the SPEC §9 figures on this machine",
        description="Benchmarks (SPEC §9): a live console with a 60 Hz pad client and "
        "recording on; headless replay speed; SC vs DLS vs inverse Jacobian side by side.",
    )
    b.add_argument("--json", action="store_true", help="print one JSON object")
    b.add_argument("--seconds", type=float, default=20.0, help="live part length (default 20)")
    b.add_argument("--replay-minutes", type=float, default=5.0, help="replay input length")
    b.add_argument("--replay-runs", type=int, default=3, help="whole replays timed (median)")
    b.add_argument("--compare-minutes", type=float, default=1.0, help="compare input length")
    b.set_defaults(func=cmd_bench)


def _add_soak(sub: argparse._SubParsersAction) -> None:
    k = sub.add_parser(
        "soak",
        help="run a live console under load for a while, then check it held up",
        description="Soak test: a live console (sim, recording on) with a 60 Hz operator "
        "client and watching pages; afterwards checks memory growth, overruns, the "
        "recording's completeness and the telemetry rate.  Exit status 1 if a check fails.",
    )
    k.add_argument("--minutes", type=float, default=10.0, help="length (default 10)")
    k.add_argument("--viewers", type=int, default=5, help="watching pages (default 5)")
    k.add_argument("--json", action="store_true", help="print one JSON object")
    k.set_defaults(func=cmd_soak)


def _add_experiments(sub: argparse._SubParsersAction) -> None:
    e = sub.add_parser(
        "experiments",
        help="reproduce the paper's experiments headless",
        description="Run the paper's experiments (single-arm reactionless, "
        "dual-arm reactionless vs symmetric, SC through the singularity, SC vs "
        "DLS vs inverse Jacobian, vibration suppression vs none) on the sim "
        "plant; write PNG figures and a Markdown report.",
    )
    e.add_argument("--out", default="experiments", help="output folder (default ./experiments)")
    e.add_argument("--model", default="trep", metavar="NAME",
                   help="'redundant' adds the 3-link arm's experiments (SPEC §4.5)")  # fmt: skip
    e.set_defaults(func=cmd_experiments)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(levelname)s %(name)s: %(message)s",
    )
    try:
        return args.func(args)
    except TrepError as exc:
        print(f"trep: error: {exc}", file=sys.stderr)
        return 2
    finally:
        # The interpreter's last full garbage collection at exit walks every object the
        # process made (0.2-0.3 s when a replay still loaded numba, less without), only
        # to hand memory back to the OS, which takes it anyway.  Frozen, it is skipped;
        # files, threads and children are closed by then, and the exit handlers still run.
        if argv is None:  # (the `trep` process itself, not a caller of main())
            gc.freeze()


if __name__ == "__main__":
    sys.exit(main())
