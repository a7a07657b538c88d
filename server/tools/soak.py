"""`trep soak`: a long run of a live console under a realistic load, then checks.

Load: one operator client streaming pad input at 60 Hz over the websocket (the
deadman is let go for a second every 20 s, as an operator does), `viewers` more
pages watching the telemetry (each sending its released pad at 60 Hz, as an open
console page does), recording on.  Every few seconds the resident memory of the
server and of the control process, the loop's overruns and the recorder are
sampled.

Checks, afterwards:
- memory: growth from the end of the warm-up (the first fifth) to the end stays
  under MEMORY_BOUND_MB for each process;
- overruns: the ratio over the measured span (SPEC §9: ≤ 0.001; reported, and a
  failure of the soak when not met);
- the recording is complete: no tick lost by the recorder, its MCAP has one /state
  message per tick written and one /input message per operator frame sent;
- every viewer got telemetry at ≥ 50 Hz, the server answered each sample within
  ANSWER_BOUND_S, and the control process stayed up (never restarted or stopped).
"""

from __future__ import annotations

import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from server.errors import TrepError
from server.tools.launch import LocalConsole, PageClient, cpu_steal, rss_mb, steal_ratio

MEMORY_BOUND_MB = {"server": 25.0, "control": 5.0}
OVERRUN_TARGET = 0.001
TELEMETRY_TARGET_HZ = 50.0
SAMPLE_S = 5.0
ANSWER_BOUND_S = 1.0  # /api/state and /api/recordings/status, asked together
Progress = Callable[[str], None]


def run_soak(seconds: float, viewers: int, progress: Progress) -> dict[str, Any]:
    stop = threading.Event()
    samples: list[dict[str, float]] = []
    with LocalConsole(seconds + 300) as console:
        health = console.get("/api/health")
        control_pid = int(health["control"]["pid"])
        starts = int(health["control"]["starts"])
        driver = PageClient(console.ws_url, True, stop)
        driver.start()
        driver.ready.wait(15)  # first: the operator holds the lease
        pages = [driver] + [PageClient(console.ws_url, False, stop) for _ in range(viewers)]
        for p in pages[1:]:
            p.start()
        progress(f"soak: 1 operator at 60 Hz, {viewers} viewers, recording on, {seconds:.0f} s")
        t0 = time.monotonic()
        steal0 = cpu_steal()
        next_sample = t0
        answer_s: list[float] = []
        while (now := time.monotonic()) - t0 < seconds:
            if now >= next_sample:
                next_sample += SAMPLE_S
                t_ask = time.monotonic()
                st = console.get("/api/state", 10.0)["status"]
                rec = console.get("/api/recordings/status", 10.0)
                answer_s.append(time.monotonic() - t_ask)
                samples.append(
                    {
                        "t": now - t0,
                        "server_mb": rss_mb(console.proc.pid),
                        "control_mb": rss_mb(control_pid),
                        "loop_tick": st["loop_tick"],
                        "overruns": st["overruns"],
                        "jitter_p99_us": st["jitter_p99_us"],
                        "rec_ticks": rec["ticks"],
                        "rec_lost": rec["lost_ticks"],
                        "rec_lag_ms": rec["lag_ms"],
                    }
                )
                s = samples[-1]
                progress(
                    f"soak: {s['t']:4.0f}/{seconds:.0f} s  server {s['server_mb']:.1f} MB  "
                    f"control {s['control_mb']:.1f} MB  overruns {s['overruns']:.0f}  "
                    f"recorded {s['rec_ticks']:.0f} ticks"
                )
            time.sleep(0.05)
        steal = steal_ratio(steal0, cpu_steal())
        stop.set()
        for p in pages:
            p.join(5.0)
        health = console.get("/api/health")
        rec_id = console.get("/api/recordings/status")["recording"]
        # A restart ends the session, so the recording is closed and its length final.
        console.post("/api/control/restart")
        final = console.get(f"/api/recordings/{rec_id}")
        progress("soak: checking the recording (MCAP export)…")
        counts = _mcap_counts(console, rec_id)
    health["control"]["restarted"] = int(health["control"]["starts"]) != starts
    result = _verdict(seconds, viewers, samples, pages, final, health, counts, answer_s)
    result["cpu_steal_ratio"] = steal
    return result


def _mcap_counts(console: LocalConsole, rec_id: str) -> dict[str, int]:
    from mcap.reader import make_reader

    with tempfile.TemporaryDirectory() as tmp:
        path = console.download(f"/api/recordings/{rec_id}.mcap", Path(tmp) / "soak.mcap")
        with path.open("rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            if summary is None or summary.statistics is None:  # our exporter always writes it
                raise TrepError(f"the MCAP export of {rec_id} has no summary: it is incomplete")
            topics = {cid: ch.topic for cid, ch in summary.channels.items()}
            return {topics[cid]: n for cid, n in summary.statistics.channel_message_counts.items()}


def _verdict(
    seconds: float,
    viewers: int,
    samples: list[dict[str, float]],
    pages: list[PageClient],
    final: dict[str, Any],
    health: dict[str, Any],
    counts: dict[str, int],
    answer_s: list[float],
) -> dict[str, Any]:
    warm = [s for s in samples if s["t"] >= 0.2 * seconds] or samples
    first, last = warm[0], warm[-1]
    growth = {
        "server": last["server_mb"] - first["server_mb"],
        "control": last["control_mb"] - first["control_mb"],
    }
    ticks = last["loop_tick"] - first["loop_tick"]
    overrun_ratio = (last["overruns"] - first["overruns"]) / max(ticks, 1.0)
    driver, watchers = pages[0], pages[1:]
    tel = [p.telemetry_hz() for p in pages]
    checks = {
        "memory_server": growth["server"] <= MEMORY_BOUND_MB["server"],
        "memory_control": growth["control"] <= MEMORY_BOUND_MB["control"],
        "overruns": overrun_ratio <= OVERRUN_TARGET,
        "recording_no_lost_ticks": final["lost_ticks"] == 0 and last["rec_lost"] == 0,
        # every tick the loop ran while sampled is in the file, and in the MCAP once
        "recording_state_complete": final["ticks"] >= last["loop_tick"]
        and counts.get("/state", -1) == final["ticks"],
        "recording_input_complete": counts.get("/input", -1) == driver.sent,
        "recording_closed": not final["active"] and not final["interrupted"],
        "telemetry_every_page": min(tel) >= TELEMETRY_TARGET_HZ,
        "pages_without_errors": all(p.error is None for p in pages),
        # each sample's pair of questions answered within ANSWER_BOUND_S
        "server_answered": max(answer_s, default=0.0) <= ANSWER_BOUND_S,
        # the control process never died, restarted or stopped itself (its last tick's
        # age is load, and the overrun figure's)
        "control_stayed_up": bool(health["control"]["process_alive"])
        and not health["control"]["restarted"]
        and health["control"]["stopped"] == "running",
    }
    return {
        "seconds": seconds,
        "viewers": viewers,
        "memory_growth_mb": growth,
        "memory_bound_mb": MEMORY_BOUND_MB,
        "memory_mb_end": {"server": last["server_mb"], "control": last["control_mb"]},
        "memory_slope_mb_per_h": _slopes(warm),
        "overrun_ratio": overrun_ratio,
        "overrun_target": OVERRUN_TARGET,
        "jitter_p99_us_median": float(np.median([s["jitter_p99_us"] for s in warm])),
        "loop_ticks": ticks,
        "recording": {
            "id": final["id"],
            "ticks": final["ticks"],
            "lost_ticks": final["lost_ticks"],
            "closed_cleanly": not final["active"] and not final["interrupted"],
            "mcap_state": counts.get("/state"),
            "mcap_input": counts.get("/input"),
            "operator_frames_sent": driver.sent,
        },
        "telemetry_hz_min": min(tel),
        "telemetry_hz_viewers": [round(p.telemetry_hz(), 1) for p in watchers],
        "page_errors": [p.error for p in pages if p.error],
        "answer_s_max": max(answer_s, default=0.0),
        "answer_bound_s": ANSWER_BOUND_S,
        "control": health["control"],
        "checks": checks,
        "passed": all(checks.values()),
        "samples": samples,
    }


def _slopes(warm: list[dict[str, float]]) -> dict[str, float]:
    if len(warm) < 3:
        return {"server": float("nan"), "control": float("nan")}
    t = np.array([s["t"] for s in warm]) / 3600.0
    return {
        k: float(np.polyfit(t, [s[f"{k}_mb"] for s in warm], 1)[0]) for k in ("server", "control")
    }


def format_report(r: dict[str, Any]) -> str:
    g, b = r["memory_growth_mb"], r["memory_bound_mb"]
    rec = r["recording"]
    lines = [
        f"TREP soak: {r['seconds']:.0f} s, 1 operator at 60 Hz + {r['viewers']} viewers, "
        "recording on",
        "",
        f"{'check':28} {'measured':>28}   bound",
        f"{'memory growth, server':28} {g['server']:25.1f} MB   ≤ {b['server']:g} MB",
        f"{'memory growth, control':28} {g['control']:25.1f} MB   ≤ {b['control']:g} MB",
        f"{'overrun ratio':28} {r['overrun_ratio']:28.5f}   ≤ {r['overrun_target']:g}",
        f"{'recording lost ticks':28} {rec['lost_ticks']:28d}   0",
        f"{'MCAP /state vs ticks':28} {rec['mcap_state']!s:>15} / {rec['ticks']:<10d}   equal",
        f"{'MCAP /input vs frames sent':28} {rec['mcap_input']!s:>15} / "
        f"{rec['operator_frames_sent']:<10d}   equal",
        f"{'telemetry, slowest page':28} {r['telemetry_hz_min']:25.1f} Hz   ≥ 50 Hz",
        "",
        f"memory at the end: server {r['memory_mb_end']['server']:.1f} MB, control "
        f"{r['memory_mb_end']['control']:.1f} MB; slope after warm-up "
        f"{r['memory_slope_mb_per_h']['server']:.1f} / "
        f"{r['memory_slope_mb_per_h']['control']:.1f} MB/h",
        f"CPU steal by the hypervisor during the run: {100 * r['cpu_steal_ratio']:.1f} % "
        "(late wake-ups of the loop are the host's: see docs/performance.md)",
        f"recording {rec['id']} closed cleanly: {rec['closed_cleanly']}; jitter p99 median "
        f"{r['jitter_p99_us_median']:.0f} µs; slowest API answer {r['answer_s_max']:.2f} s "
        f"(≤ {r['answer_bound_s']:g} s)",
    ]
    failed = [k for k, ok in r["checks"].items() if not ok]
    lines.append("")
    lines.append("PASSED" if not failed else "FAILED: " + ", ".join(failed))
    return "\n".join(lines)
