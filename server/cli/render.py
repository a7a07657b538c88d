"""`trep render` (SPEC §7): a recording to an MP4."""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

log = logging.getLogger("trep")


def cmd_render(args: argparse.Namespace) -> int:
    from server.render.source import load
    from server.render.video import Options, parse_size, render

    w, h = parse_size(args.size)
    opts = Options(w, h, args.fps, args.t_from, args.t_to, args.speed, args.magnify)
    src = load(Path(args.recording))
    last = [-1]

    def show(i: int, n: int) -> None:
        pct = 100 * i // n
        if pct // 5 != last[0] // 5 or i == n:
            last[0] = pct
            print(f"render: {pct:3d} % ({i}/{n} frames)", file=sys.stderr, flush=True)

    got = render(src, Path(args.out), opts, None if args.quiet else show)
    n = got["frames"]
    per = {k: 1e3 * got[k] / n for k in ("draw_s", "strip_s", "encode_s")}
    log.info(
        "rendered %.1f s of %s into %d frames -> %s (per frame: draw %.1f ms, strip and "
        "captions %.1f ms, encode %.1f ms)",
        got["seconds"],
        src.name,
        n,
        args.out,
        per["draw_s"],
        per["strip_s"],
        per["encode_s"],
    )
    return 0


def add(sub: argparse._SubParsersAction) -> None:
    r = sub.add_parser(
        "render",
        help="a recording to an MP4 video (MuJoCo's offscreen renderer)",
        description="Render a recording (SPEC §7): the robot from above, the bent beam, "
        "the arms tinted near a singularity, the tip trail; a strip of x_b and det J with "
        "a time cursor, the state strip, the events as captions.",
    )
    r.add_argument("recording", help="a recording's folder (recordings/ID) or a §8.2 .csv")
    r.add_argument("--out", required=True, metavar="FILE.mp4")
    r.add_argument("--size", default="1280x720", help="WxH (default 1280x720)")
    r.add_argument("--fps", type=float, default=30.0)
    r.add_argument("--from", dest="t_from", type=float, default=0.0, metavar="S")
    r.add_argument("--to", dest="t_to", type=float, default=None, metavar="S")
    r.add_argument("--speed", type=float, default=1.0, help="recording s per video s")
    r.add_argument("--magnify", type=float, default=20.0, help="the base deflection drawn ×M")
    r.add_argument("-q", "--quiet", action="store_true")
    r.set_defaults(func=cmd_render)
