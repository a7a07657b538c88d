"""The predictive display's figures for `trep bench` (SPEC §9, §12): the phantom's
error under every preset of both models, headless (tools/phantom_errors.py), and what it
costs live at an 8 s round trip (its worker's share of a core, its re-sync rate, the
loop's overruns meanwhile)."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

from server.tools.delay_task import delay_task
from server.tools.launch import LocalConsole, PageClient
from server.tools.phantom_errors import phantom_table

Progress = Callable[[str], None]


def bench_phantom(seconds: float, progress: Progress) -> dict[str, Any]:
    """`predict_tip_err_p95_mm`: the worst p95 at a 6 s round trip of the presets whose
    law feeds no sensor noise into motion (`…_noisy_mm`: of those that do);
    `predict_band_coverage`: the band's worst preset;
    `delay_task_ratio`: the scripted reach task through it (tools/delay_task.py)."""
    progress(f"phantom: every preset of both models, 6 s round trip, {seconds:g} s each…")
    table = phantom_table(6.0, seconds, progress)
    worst = max((r for r in table if not r["feeds_noise"]), key=lambda r: r["tip_err_p95_mm"])
    noisy = max((r for r in table if r["feeds_noise"]), key=lambda r: r["tip_err_p95_mm"])
    thinnest = min(table, key=lambda r: r["band_coverage"])
    progress("phantom: the reach task at a 6 s round trip: phantom, move-and-wait, no delay…")
    return delay_task(6.0) | {
        "predict_tip_err_p95_mm": worst["tip_err_p95_mm"],
        "predict_worst_preset": f"{worst['model']} {worst['preset']}",
        "predict_x_b_err_p95_mm": max(r["x_b_err_p95_mm"] for r in table),
        "predict_tip_err_p95_noisy_mm": noisy["tip_err_p95_mm"],
        "predict_noisy_worst_preset": f"{noisy['model']} {noisy['preset']}",
        # the band (SPEC §12): its worst preset's coverage, and its width under `sc`
        "predict_band_coverage": thinnest["band_coverage"],
        "predict_band_worst_preset": f"{thinnest['model']} {thinnest['preset']}",
        "predict_band_sc_p95_mm": max(r["band_tip_p95_mm"] for r in table if r["preset"] == "sc"),
        "phantom_table": table,
    }


def bench_phantom_live(seconds: float, progress: Progress) -> dict[str, Any]:
    """The phantom live at an 8 s round trip with its band, and beside it without (what
    the ensemble costs, side by side in one run)."""
    out = phantom_live(seconds, progress, 8)
    bare = phantom_live(seconds, progress, 0)
    return out | {
        "phantom_cpu_share_8s_no_band": bare["phantom_cpu_share_8s"],
        "phantom_resync_hz_no_band": bare["phantom_resync_hz"],
        "phantom_cycle_ms_p50_no_band": bare["phantom_cycle_ms_p50"],
        "phantom_live_tip_p95_mm_no_band": bare["phantom_live_tip_p95_mm"],
    }


def phantom_live(seconds: float, progress: Progress, members: int) -> dict[str, Any]:
    """A console through an 8 s round trip, driven at 60 Hz for 8 s + `seconds`, its
    band's ensemble `members` twins."""
    progress(f"phantom: live through an 8 s round trip, {members} band members, {8 + seconds:g} s…")
    errs: list[dict[str, float]] = []

    def on_telemetry(msg: dict[str, Any]) -> None:
        if msg.get("predict_err"):
            errs.append(msg["predict_err"])

    stop = threading.Event()
    args = ("--link-delay", "8", "--band-members", str(members))
    with LocalConsole(seconds + 120, *args) as console:
        driver = PageClient(console.ws_url, True, stop, on_telemetry)
        driver.start()
        driver.ready.wait(15)
        time.sleep(8.0)  # the first confirmed state comes down 4 s on; the phantom starts
        h0 = console.get("/api/health")
        s0 = console.get("/api/state")["status"]
        t0 = time.monotonic()
        time.sleep(seconds)
        h1 = console.get("/api/health")
        s1 = console.get("/api/state")["status"]
        span = time.monotonic() - t0
        stop.set()
        driver.join(5.0)
    ph0, ph1 = h0["phantom"], h1["phantom"]
    ticks = max(s1["loop_tick"] - s0["loop_tick"], 1.0)
    return {
        "phantom_cpu_share_8s": ph1["worker_cpu_share"],
        "phantom_resync_hz": (ph1["resyncs"] - ph0["resyncs"]) / span,
        "phantom_cycle_ms_p50": ph1["cycle_ms_p50"],
        # the band's ensemble beside it (SPEC §12: ≤ half a core more)
        "phantom_ensemble_cpu_share_8s": ph1["ensemble_cpu_share"],
        "phantom_member_resync_hz": (ph1["member_resyncs"] - ph0["member_resyncs"]) / span,
        "phantom_live_band_coverage": errs[-1].get("band_coverage") if errs else None,
        "phantom_live_tip_p95_mm": errs[-1]["tip_p95_mm"] if errs else float("nan"),
        "phantom_live_checked": errs[-1]["checked"] if errs else 0,
        "overrun_ratio_linked_8s": (s1["overruns"] - s0["overruns"]) / ticks,
        "phantom_error": ph1["error"],
    }
