"""`trep bench` (SPEC §9): measure on this machine, side by side in one run.

- live: a real `trep serve` (sim plant, recording on) with a browser-like client
  streaming pad input at 60 Hz over the websocket and reading the telemetry:
  loop rate, period jitter, overruns, tick time, input → command latency,
  telemetry rate;
- replay: headless replay speed (sim seconds per wall second);
- controllers: SC vs DLS vs inverse Jacobian through the singularity (time per
  tick, direction error, peak joint speed), on the same input.
"""

from __future__ import annotations

import os
import platform
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from server.errors import TrepError
from server.tools.launch import LocalConsole, PageClient, cpu_steal, steal_ratio

Progress = Callable[[str], None]
TARGETS = {
    "loop_hz": ("≈", 1000.0),  # the configured rate, to 0.1 %
    "period_jitter_p99_us": ("≤", 200.0),
    "overrun_ratio": ("≤", 0.001),
    "tick_p99_us": ("≤", 250.0),
    "replay_rtf": ("≥", 100.0),
    "input_to_command_p99_ms": ("≤", 5.0),
    "telemetry_hz": ("≥", 50.0),
}


def machine() -> dict[str, Any]:
    model = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import mujoco

    return {
        "platform": platform.platform(),
        "cpu": model or platform.processor(),
        "cpus": os.cpu_count(),
        "python": platform.python_version(),
        "mujoco": mujoco.__version__,
    }


# -- controllers and replay (in process) ------------------------------------------------


def bench_controllers() -> dict[str, dict[str, float]]:
    from server.tools.analysis import Log, direction_error_deg, max_joint_speed
    from server.tools.inputs import APPROACH, APPROACH_START, track_from_segments
    from server.tools.replay import make_config, run_replay

    track = track_from_segments(APPROACH)
    out = {}
    for preset in ("sc", "dls", "jinv"):
        cfg = make_config(preset, [APPROACH_START])
        t0 = time.perf_counter()
        data = run_replay(track, cfg)
        wall = time.perf_counter() - t0
        log = Log(data)
        err = direction_error_deg(log, sc_sign=preset == "sc")
        out[preset] = {
            "tick_us": 1e6 * wall / len(data),
            "direction_error_p99_deg": float(np.percentile(err, 99)),
            "direction_error_median_deg": float(np.median(err)),
            "peak_joint_speed": max_joint_speed(log),
            "peak_base_deflection_mm": float(1e3 * np.max(np.abs(log.x_b))),
        }
    return out


def bench_replay(minutes: float) -> dict[str, float]:
    from server.tools.inputs import long_track
    from server.tools.replay import make_config, run_replay

    track = long_track(minutes)
    t0 = time.perf_counter()
    data = run_replay(track, make_config("sc"))
    wall = time.perf_counter() - t0
    return {
        "replay_rtf": track.duration / wall,
        "replay_sim_s": track.duration,
        "replay_wall_s": wall,
        "replay_ticks": len(data),
    }


# -- live ---------------------------------------------------------------------------------


def bench_live(seconds: float, progress: Progress) -> dict[str, Any]:
    ages: dict[int, float] = {}
    tel_times: list[float] = []

    def on_telemetry(msg: dict[str, Any]) -> None:
        if not msg.get("state"):
            return
        tel_times.append(time.monotonic())
        st = msg["status"]
        seq = int(st.get("input_seq") or -1)
        if seq > 0 and seq not in ages and st.get("input_age_ms") is not None:
            ages[seq] = float(st["input_age_ms"])  # receipt → the tick that used it

    with LocalConsole(seconds + 120) as console:
        progress(f"live: console up; a 60 Hz pad client drives for {seconds:.0f} s")
        stop = threading.Event()
        page = PageClient(console.ws_url, True, stop, on_telemetry)
        page.start()
        page.ready.wait(15)
        time.sleep(1.0)  # released first (arms the loop), then measured while driving
        before = console.get("/api/state")["status"]
        before["_t"] = time.monotonic()
        steal0 = cpu_steal()
        tel_times.clear()
        samples: list[dict[str, float]] = []
        t0 = time.monotonic()
        while (now := time.monotonic()) - t0 < seconds:
            time.sleep(max(0.0, 1.0 - (now - t0) % 1.0))
            samples.append(console.get("/api/state")["status"])
            progress(f"live: {time.monotonic() - t0:.0f}/{seconds:.0f} s")
        after = console.get("/api/state")["status"]
        t_after = time.monotonic()
        steal = steal_ratio(steal0, cpu_steal())
        stop.set()
        page.join(3.0)
        if page.error:
            raise TrepError(f"the bench's pad client failed: {page.error}")
        health = console.get("/api/health")
    ticks = after["loop_tick"] - before["loop_tick"]
    jit = [s["jitter_p99_us"] for s in samples] or [after["jitter_p99_us"]]
    tick = [s["tick_p99_us"] for s in samples] or [after["tick_p99_us"]]
    lat = [v for k, v in ages.items() if k > 0]
    span = (tel_times[-1] - tel_times[0]) if len(tel_times) > 1 else 0.0
    return {
        "loop_hz": ticks / (t_after - before["_t"]),
        "period_jitter_p99_us": float(np.median(jit)),
        "period_jitter_p99_us_max": float(np.max(jit)),
        "overrun_ratio": (after["overruns"] - before["overruns"]) / max(ticks, 1),
        "tick_p99_us": float(np.median(tick)),
        "tick_p99_us_max": float(np.max(tick)),
        "input_to_command_p99_ms": float(np.percentile(lat, 99)) if lat else float("nan"),
        "input_to_command_median_ms": float(np.median(lat)) if lat else float("nan"),
        "telemetry_hz": (len(tel_times) - 1) / span if span > 0 else 0.0,
        "recording_lost_ticks": health["recording"]["lost_ticks"],
        "recording_error": health["recording"]["error"],
        "live_seconds": seconds,
        "cpu_steal_ratio": steal,
    }


def run_bench(seconds: float, replay_minutes: float, progress: Progress) -> dict[str, Any]:
    progress("machine: " + ", ".join(f"{k} {v}" for k, v in machine().items()))
    result: dict[str, Any] = {"machine": machine()}
    progress("controllers: SC vs DLS vs inverse Jacobian through the singularity…")
    result["controllers"] = bench_controllers()
    progress(f"replay: {replay_minutes:g} min of operator input, headless…")
    result.update(bench_replay(replay_minutes))
    result.update(bench_live(seconds, progress))
    result["targets"] = {
        k: {"target": f"{op} {v:g}", "met": _met(result[k], op, v)}
        for k, (op, v) in TARGETS.items()
    }
    return result


def _met(x: float, op: str, v: float) -> bool:
    if op == "≈":
        return abs(x - v) <= 1e-3 * v
    return bool(x >= v if op == "≥" else x <= v)


def format_table(r: dict[str, Any]) -> str:
    lines = [
        f"TREP bench on {r['machine']['cpu']} ({r['machine']['cpus']} CPUs), "
        f"{r['machine']['platform']}",
        "",
    ]
    lines.append(f"{'figure':28} {'measured':>12}   target")
    for k, (op, v) in TARGETS.items():
        met = "ok" if r["targets"][k]["met"] else "NOT MET"
        lines.append(f"{k:28} {r[k]:12.4g}   {op} {v:g}  {met}")
    lines += [
        "",
        "controllers through the singularity (same input, one run):",
        f"{'':6} {'tick µs':>9} {'dir err p99°':>13} {'peak |θ̇|':>9} {'peak x_b mm':>12}",
    ]
    for name, c in r["controllers"].items():
        lines.append(
            f"{name:6} {c['tick_us']:9.1f} {c['direction_error_p99_deg']:13.3f} "
            f"{c['peak_joint_speed']:9.2f} {c['peak_base_deflection_mm']:12.2f}"
        )
    lines.append("")
    lines.append(
        f"live {r['live_seconds']:g} s with a 60 Hz pad client and recording on: "
        f"jitter p99 max {r['period_jitter_p99_us_max']:.0f} µs, tick p99 max "
        f"{r['tick_p99_us_max']:.0f} µs, input→command median "
        f"{r['input_to_command_median_ms']:.2f} ms, recording lost "
        f"{r['recording_lost_ticks']} ticks; CPU stolen by the hypervisor "
        f"{100 * r['cpu_steal_ratio']:.1f} %"
    )
    return "\n".join(lines)
