"""`render_rtf` (SPEC §9, §7): seconds of recording rendered per wall second at
1280x720 and 30 fps in software GL, and where a frame's time goes."""

from __future__ import annotations

import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

Progress = Callable[[str], None]


def bench_render(progress: Progress, seconds: float = 10.0) -> dict[str, Any]:
    from server.inputfile import read_input_csv
    from server.recording.as_csv import write_state_csv
    from server.render.source import load
    from server.render.video import Options, render
    from server.tools.replay import make_config, run_replay

    track = read_input_csv(Path(__file__).with_name("data") / "paper-input.csv")
    with tempfile.TemporaryDirectory(prefix="trep-bench-render-") as tmp:
        csv = Path(tmp) / "paper.csv"
        write_state_csv(csv, run_replay(track, make_config("sc", [])))
        src = load(csv)
        span = min(seconds, src.duration - 0.01)
        progress(f"render: {span:.0f} s of a recording at 1280x720, 30 fps…")
        t0 = time.perf_counter()
        got = render(src, Path(tmp) / "paper.mp4", Options(t_to=span))
        wall = time.perf_counter() - t0
    n = got["frames"]
    return {
        "render_rtf": span / wall,
        "render_frame_ms": {k[:-2]: 1e3 * got[k] / n for k in ("draw_s", "strip_s", "encode_s")}
        | {"whole": 1e3 * wall / n},
    }
