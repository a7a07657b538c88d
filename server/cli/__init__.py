"""The `trep` command line (SPEC §8.1): one module a group of commands, each with its
arguments beside it."""

from __future__ import annotations

import argparse
import gc
import logging
import sys

from server.cli import identify, live, measure, offline, render
from server.errors import TrepError


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="trep", description="TREP operator console")
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = p.add_subparsers(dest="command", required=True)
    offline.add(sub)
    live.add(sub)
    measure.add(sub)
    identify.add(sub)
    render.add(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    if (sys.argv[1:] if argv is None else argv)[:1] == ["render"]:
        from server.render.gl import choose_gl

        try:  # before mujoco is imported: it reads MUJOCO_GL once
            choose_gl()
        except TrepError as exc:
            print(f"trep: error: {exc}", file=sys.stderr)
            return 2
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
