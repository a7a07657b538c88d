"""#24's measure: a 10 s drive from the fake pad with the 3D view on (or the 2D one),
in Debian's Chromium, headless: how often the loop found the input stale, whether the
page was disarmed ("RELEASE ONCE TO ARM" with the deadman held), how far apart its
frames came, and whether it gave way to the 2D view.  One JSON line.

    .venv/bin/python -m tests.browser.input_stalls [WxH] [3d|2d]

Not a test: a measurement, for before/after figures (it starts its own `trep serve`)."""

from __future__ import annotations

import json
import math
import sys
import tempfile
import time
from pathlib import Path

from playwright.sync_api import sync_playwright

from tests.browser.conftest import (
    CANVAS_MS,
    CHROMIUM,
    FAKE_PAD,
    FLAGS,
    STALL_PROBE,
    STALL_PROBE_END,
    VIEW_2D,
    VIEW_ON,
)
from tests.serve_util import ServerProcess

DEADMAN = 4


def measure(width: int, height: int, kind: str = "3d", seconds: float = 10.0) -> dict:
    srv = ServerProcess(Path(tempfile.mkdtemp()) / "serve.log", lifetime_s=300)
    try:
        srv.wait_healthy()
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
            page = browser.new_page(viewport={"width": width, "height": height})
            page.add_init_script(FAKE_PAD)
            page.add_init_script(VIEW_ON if kind == "3d" else VIEW_2D)
            page.goto(srv.url)
            page.wait_for_selector("#conn.ok", timeout=30_000)
            if kind == "3d":
                page.frame_locator("#view").locator("canvas").first.wait_for(timeout=CANVAS_MS)
            time.sleep(2.0)
            page.evaluate("window.__setPad([0, 0, 0, 0], [])")
            time.sleep(0.5)
            page.evaluate(f"window.__setPad([0, 0, 0, 0], [{DEADMAN}])")  # held: it arms
            time.sleep(0.5)
            page.evaluate(STALL_PROBE)
            t0 = time.monotonic()
            while (t := time.monotonic() - t0) < seconds:
                x, y = 0.6 * math.sin(1.3 * t), 0.5 * math.cos(0.9 * t)
                page.evaluate(f"window.__setPad([{x:.3f}, {y:.3f}, 0, 0], [{DEADMAN}])")
                time.sleep(0.05)
            p = page.evaluate(STALL_PROBE_END)
            kind = page.input_value("#view-kind")
            note = page.inner_text("#view-note")
            browser.close()
    finally:
        srv.stop()
    return {
        "size": f"{width}x{height}",
        "stale_episodes": p["stale"],
        "disarmed": p["states"].get("RELEASE ONCE TO ARM", 0) > 0,
        "arming_samples": p["states"],
        "frames": p["frames"],
        "frames_over_80ms": p["late"],
        "frame_gap_max_ms": round(p["maxGap"]),
        "view_at_end": kind,
        "view_note": note,
    }


if __name__ == "__main__":
    w, h = (int(v) for v in (sys.argv[1] if len(sys.argv) > 1 else "1600x1000").split("x"))
    kind = sys.argv[2] if len(sys.argv) > 2 else "3d"
    sys.stdout.write(json.dumps(measure(w, h, kind)) + "\n")
