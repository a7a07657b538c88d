"""`trep serve` and `trep emulator`: the console and the I/O box it may drive."""

from __future__ import annotations

import argparse
import logging
import sys

from server.errors import TrepError, problems

log = logging.getLogger("trep")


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
            "plant_model": args.plant_model,
            "token": args.token,
            "recordings": args.recordings,
            "viser_port": args.viser_port,
            "preset": args.preset,
            "keep_gb": args.keep_gb,
            "foxglove": args.foxglove,
            "tls_cert": args.tls_cert,
            "tls_key": args.tls_key,
            "insecure_http": args.insecure_http or None,
            "tasks": args.tasks,
            "db": args.db,
            "link_delay": args.link_delay,
            "uplink_delay": args.uplink_delay,
            "downlink_delay": args.downlink_delay,
            "link_jitter": args.link_jitter,
            "link_loss": args.link_loss,
            "link_estop": args.link_estop,
            "band_members": args.band_members,
            "band_wide_mm": args.band_wide_mm,
        }.items()
        if v is not None
    }
    try:
        settings = Settings(**given)
    except ValidationError as exc:
        raise TrepError(f"bad configuration: {problems(exc)}") from None
    from server.training.live import open_training

    training = open_training(settings)  # a bad task file, an unreachable --db: exit 2 here
    import uvicorn

    from server.console.app import create_app
    from server.control.tick import warm_up

    warm_up()  # a first run builds the tick here, with a word, not in the control process

    url = f"{settings.scheme}://{settings.host}:{settings.port}/"
    print(f"TREP console: open {url} in a browser (Ctrl-C to stop)", file=sys.stderr, flush=True)
    if settings.insecure:
        log.warning(
            "serving %s over plain HTTP (--insecure-http): the token and cookie "
            "cross the network in clear, and browsers give the Gamepad API only to "
            "secure pages",
            settings.host,
        )
    tls = {}
    if settings.tls:
        tls = {"ssl_certfile": str(settings.tls_cert), "ssl_keyfile": str(settings.tls_key)}
    uvicorn.run(
        create_app(settings, training=training),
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

    from server.plant.calibration import resolve_calibration
    from server.plant.emulator import EmulatorConfig, IOBoxEmulator
    from server.plant.sim import SimConfig, resolve_plant_model

    model = resolve_plant_model(args.model, "--model") if args.model else None
    try:
        sim = SimConfig(seed=args.seed, **({"model_path": model} if model else {}))
    except ValidationError as exc:
        raise TrepError(f"bad emulator option: {problems(exc)}") from None
    given = {
        "listen": args.listen,
        "loss": args.loss,
        "delay_ms": args.delay_ms,
        "dead_after_s": args.dead_after,
        "seed": args.seed,
        "sim": sim,
    }
    if args.calibration:
        given["calibration"] = resolve_calibration(args.calibration)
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


def add(sub: argparse._SubParsersAction) -> None:
    _add_serve(sub)
    _add_emulator(sub)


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
    s.add_argument(
        "--model",
        help="the sim plant's model: trep (default), redundant (a 3-link "
        "upper arm, SPEC §2.6) or an MJCF file",
    )
    s.add_argument(
        "--plant-model",
        help="what the sim plant really runs while the controllers "
        "believe --model: testbed-like (SPEC §14) or an MJCF file",
    )
    s.add_argument("--token", help="operator token (or TREP_TOKEN)")
    s.add_argument("--recordings", help="recordings folder (default ./recordings)")
    s.add_argument("--viser-port", type=int, help="3D view port on 127.0.0.1 (default 8081)")
    s.add_argument(
        "--preset",
        help="preset at start (default sc; redundant-reactionless on the redundant model)",
    )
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
    s.add_argument(
        "--tasks",
        help="an instructor's folder of training task files (*.toml), "
        "beside the shipped ones (SPEC §13)",
    )
    s.add_argument(
        "--db",
        help="the training database: postgresql://USER@HOST[:PORT]/NAME for a "
        "training centre (default: a SQLite file in the recordings folder)",
    )
    link = s.add_argument_group("the space link, emulated (SPEC §12; also GET/PUT /api/link)")
    link.add_argument(
        "--link-delay",
        type=float,
        metavar="S",
        help="round trip, s (0-60; half each way unless a way is given)",
    )
    link.add_argument("--uplink-delay", type=float, metavar="S", help="ground → onboard, s")
    link.add_argument("--downlink-delay", type=float, metavar="S", help="onboard → ground, s")
    link.add_argument(
        "--link-jitter", type=float, metavar="S", help="extra delay up to S, order kept (0-5)"
    )
    link.add_argument(
        "--link-loss",
        type=float,
        metavar="P",
        help="share of input and telemetry frames dropped (0-1)",
    )
    link.add_argument(
        "--link-estop",
        choices=("immediate", "delayed"),
        help="immediate (default): the e-stop never waits for the link; delayed: "
        "training, the stop travels the uplink and the page counts down (sim only)",
    )
    link.add_argument(
        "--band-members",
        type=int,
        metavar="N",
        help="the phantom's band: twins in its ensemble (default 8, 0-32; 0: no band)",
    )
    link.add_argument(
        "--band-wide-mm",
        type=float,
        metavar="MM",
        help="the band is wide past this (default 2): the page says why, a plan marks it",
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
    m.add_argument(
        "--model",
        help="the testbed the box drives (SPEC §14): trep (default), testbed-like, or an MJCF file",
    )
    m.add_argument(
        "--calibration",
        help="the box's true calibration TOML: the shipped one (default), testbed-like, or a file",
    )
    m.add_argument("--loss", type=float, default=0.0, help="packet loss probability, each way")
    m.add_argument("--delay-ms", type=float, default=0.0, help="extra delay on status packets")
    m.add_argument("--dead-after", type=float, help="go silent after this many seconds")
    m.add_argument("--seed", type=int, default=0, help="seed of the loss and sensor noise")
    m.set_defaults(func=cmd_emulator)
