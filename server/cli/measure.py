"""`trep bench`, `trep soak` and `trep experiments`: figures of this build on this machine."""

from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

from server.cli.common import print_result
from server.errors import TrepError

log = logging.getLogger("trep")


def cmd_bench(args: argparse.Namespace) -> int:

    from server.tools.bench import format_table, run_bench

    if args.seconds < 3 or args.replay_minutes <= 0 or args.compare_minutes <= 0:
        raise TrepError(
            "--seconds must be at least 3, --replay-minutes and --compare-minutes positive"
        )
    if args.replay_runs < 1:
        raise TrepError("--replay-runs must be at least 1")
    if not args.phantom_seconds >= 8:  # (1 s to settle, a 6 s round trip, re-syncs)
        raise TrepError("--phantom-seconds must be at least 8 (a 6 s round trip ahead)")
    if not 20 <= args.calibration_seconds <= 120:
        raise TrepError("--calibration-seconds must be 20 to 120 (SPEC §14's run is 60-120)")
    result = run_bench(
        args.seconds,
        args.replay_minutes,
        lambda m: print(f"bench: {m}", file=sys.stderr, flush=True),
        args.compare_minutes,
        args.replay_runs,
        args.phantom_seconds,
        args.calibration_seconds,
    )
    print_result(result, args.json, format_table)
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
    print_result(result, args.json, format_report)
    return 0 if result["passed"] else 1


def cmd_experiments(args: argparse.Namespace) -> int:
    from server.tools.experiments import EXPERIMENTS, run_experiments
    from server.tools.experiments_redundant import REDUNDANT_EXPERIMENTS

    out = Path(args.out)
    t0 = time.perf_counter()
    if args.model not in ("trep", "redundant"):
        raise TrepError(f"--model {args.model}: the experiments know 'trep' and 'redundant'")
    todo = EXPERIMENTS + (REDUNDANT_EXPERIMENTS if args.model == "redundant" else [])
    report = run_experiments(out, lambda msg: print(msg, file=sys.stderr, flush=True), todo)
    log.info(
        "experiments done in %.0f s: figures and report in %s (open %s)",
        time.perf_counter() - t0,
        out,
        report,
    )
    return 0


def cmd_robustness(args: argparse.Namespace) -> int:
    import json
    import sys

    from server.plant.calibration import load_calibration, resolve_calibration
    from server.plant.sim import check_truth, resolve_model, resolve_plant_model
    from server.tools.robustness import robustness, table

    truth = resolve_plant_model(args.truth, "--truth")
    truth_cal = None
    if args.truth_calibration:
        truth_cal = resolve_calibration(args.truth_calibration)
        load_calibration(truth_cal)  # (PlantError naming what is wrong, before any run)
    check_truth(resolve_model("trep"), truth)
    if not 20.0 <= args.calibration_s <= 120.0:
        raise TrepError("--calibration-s: 20 to 120 s")
    say = (lambda m: print(m, file=sys.stderr, flush=True)) if not args.quiet else (lambda m: None)
    r = robustness(
        truth, say, args.calibration_s, args.phantom_seconds, truth_calibration=truth_cal
    )
    print(json.dumps(r, default=float) if args.json else table(r))
    return 0


def add(sub: argparse._SubParsersAction) -> None:
    _add_bench(sub)
    _add_soak(sub)
    _add_experiments(sub)
    r = sub.add_parser(
        "robustness",
        help="the console's figures when the robot is not its model (SPEC §14)",
        description="For a truth: the figures with the controllers on the matched model, "
        "on the nominal model, and on the model fitted from one calibration run.",
    )
    r.add_argument("--truth", required=True, help="testbed-like or an MJCF file of the robot")
    r.add_argument(
        "--truth-calibration",
        help="testbed-like or a calibration.toml: the robot's I/O box as it "
        "really is (the sim's sensors and drives err so)",
    )
    r.add_argument("--calibration-s", type=float, default=90.0, help="the calibration run, s")
    r.add_argument("--phantom-seconds", type=float, default=20.0, help="the phantom's drive")
    r.add_argument("--json", action="store_true", help="print one JSON object")
    r.add_argument("-q", "--quiet", action="store_true")
    r.set_defaults(func=cmd_robustness)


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
    b.add_argument(
        "--phantom-seconds",
        type=float,
        default=20.0,
        help="the phantom's drive per preset (default 20; at least 8)",
    )
    b.add_argument(
        "--calibration-seconds",
        type=float,
        default=90.0,
        help="the calibration run identified on the testbed-like truth",
    )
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
    e.add_argument(
        "--model",
        default="trep",
        metavar="NAME",
        help="'redundant' adds the 3-link arm's experiments (SPEC §4.5)",
    )
    e.set_defaults(func=cmd_experiments)
