"""`trep bench` (SPEC §9): measure on this machine, side by side in one run.

- live: a real `trep serve` (sim plant, recording on) with a browser-like client
  streaming pad input at 60 Hz over the websocket and reading the telemetry:
  loop rate, period jitter, overruns, tick time, input → command latency,
  telemetry rate;
- replay: headless replay speed (sim seconds per wall second) of a whole `trep
  replay` process, beside MuJoCo's own speed (its step alone, compiled) measured in
  the same run; `trep compare` of every preset against the sum of their single
  replays; the cost of each piece of a tick;
- controllers: SC vs DLS vs inverse Jacobian through the singularity (time per
  tick, direction error, peak joint speed), on the same input.

Percentiles are over every tick of the window (the loop's histograms), never a
median of per-second figures.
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

from server.control.controller import control_step
from server.control.exchange import hist_percentile
from server.control.gamepad import OperatorCommand
from server.errors import TrepError
from server.jit import jit
from server.plant.sim_kernel import sim_kernel, sim_read, sim_write
from server.tools.bench_identify import bench_identify
from server.tools.bench_offline import bench_compare, bench_replay, bench_sweep
from server.tools.bench_phantom import bench_phantom, bench_phantom_live
from server.tools.bench_render import bench_render
from server.tools.launch import LocalConsole, PageClient, cpu_steal, steal_ratio

Progress = Callable[[str], None]
TARGETS = {
    "loop_hz": ("≈", 1000.0),  # the configured rate, to 0.1 %
    "period_jitter_p99_us": ("≤", 200.0),
    "overrun_ratio": ("≤", 0.001),
    "tick_p99_us": ("≤", 60.0),
    "replay_rtf": ("≥", 150.0),
    "compare_speedup": ("≥", 1.6),
    "input_to_command_p99_ms": ("≤", 5.0),
    "startup_s": ("≤", 3.0),
    "telemetry_hz": ("≥", 50.0),
    "replay_rtf_min": ("≥", 150.0),
    "sweep_speedup": ("≥", 1.8),
    "predict_tip_err_p95_mm": ("≤", 0.5),
    "predict_tip_err_p95_noisy_mm": ("≤", 1.0),
    "predict_band_coverage": ("≥", 0.90),
    "predict_band_sc_p95_mm": ("≤", 0.1),
    "delay_task_ratio": ("≤", 1.3),
    "identify_err_pct_max": ("≤", 2.0),
    "mismatch_phantom_p95_mm": ("≤", 1.0),
    "render_rtf": ("≥", 1.0),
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


def mujoco_step_us(n: int) -> float:
    """MuJoCo's own step on the TREP model, from compiled code: its floor per tick."""
    from server.plant.sim import SimConfig, SimPlant

    plant = SimPlant(SimConfig())
    plant.configure()
    plant.activate()
    plant.prepare()
    k = plant.kernel_args()
    _steps(k, 10)
    t0 = time.perf_counter()
    _steps(k, n)
    return (time.perf_counter() - t0) / n * 1e6


def tick_pieces(n: int = 100_000) -> dict[str, float]:
    """µs per tick of each piece, each run n times from compiled code."""
    from server.control.controller import ControlConfig, Controller
    from server.control.tick import N_COLUMNS, run_ticks
    from server.plant.sim import SimConfig, SimPlant

    plant = SimPlant(SimConfig())
    plant.configure()
    plant.activate()
    ctrl = Controller(ControlConfig(), plant.control_dt)
    plant.prepare(n + 10)
    k = plant.kernel_args()
    out: dict[str, float] = {}
    for name, fn in (
        ("mujoco_step", lambda m: _steps(k, m)),
        ("sensors", lambda m: _reads(k, m)),
        ("controllers_and_limits", lambda m: _controls(ctrl.params, ctrl.state, m)),
    ):
        fn(10)
        t0 = time.perf_counter()
        fn(n)
        out[name] = (time.perf_counter() - t0) / n * 1e6
    cmd = np.array([[0.0, 0.05, 0.0, 0.0, 1.0, 0.0]])
    rows = np.zeros((n, N_COLUMNS))
    t0 = time.perf_counter()
    run_ticks(plant, ctrl, np.zeros(1), cmd, np.zeros(1, bool), rows)
    out["whole_tick"] = (time.perf_counter() - t0) / n * 1e6
    return out


@jit
def _steps(ka, n):
    k = sim_kernel(*ka)
    for _ in range(n):
        sim_write(k, (0.0, 0.0, 0.0, 0.0, 0.0))


@jit
def _reads(ka, n):
    k = sim_kernel(*ka)
    acc = 0.0
    for _ in range(n):
        k.gauge_state[1] = 0.0  # the same noise sample again: the cost, not the values
        r = sim_read(k)
        acc += r.defl + r.q[0]  # the reading's defl and q_u1, so nothing is left out
    return acc


@jit
def _controls(p, s, n):
    cmd = OperatorCommand((0.0, 0.05), (0.0, 0.0), True, False)
    q, dq = (1.2, 0.6, 0.0, 1.5, 0.1), (0.1, -0.1, 0.0, 0.0, 0.0)  # joint slots
    acc = 0.0
    for _ in range(n):
        out, s = control_step(p, s, q, dq, 1e-4, cmd)
        acc += out.dq[0]
    return acc


# -- live ---------------------------------------------------------------------------------


def _hist(console: LocalConsole) -> dict[str, np.ndarray]:
    """The loop's timing histograms (every tick since it started), as arrays."""
    h = console.get("/api/loop/timing")
    out = {}
    for key in ("tick", "late", "work"):
        a = np.zeros(h["bins"])
        for b, c in h[key].items():
            a[int(b)] = c
        out[key] = a
    return out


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
        startup = console.startup_s
        progress(
            f"live: console up in {startup:.2f} s; a 60 Hz pad client drives for {seconds:.0f} s"
        )
        stop = threading.Event()
        page = PageClient(console.ws_url, True, stop, on_telemetry)
        page.start()
        page.ready.wait(15)
        time.sleep(1.0)  # released first (arms the loop), then measured while driving
        before = console.get("/api/state")["status"]
        before["_t"] = time.monotonic()
        hist0 = _hist(console)
        steal0 = cpu_steal()
        tel_times.clear()
        t0 = time.monotonic()
        while (now := time.monotonic()) - t0 < seconds:
            time.sleep(max(0.0, 1.0 - (now - t0) % 1.0))
            progress(f"live: {time.monotonic() - t0:.0f}/{seconds:.0f} s")
        after = console.get("/api/state")["status"]
        hist1 = _hist(console)
        t_after = time.monotonic()
        steal = steal_ratio(steal0, cpu_steal())
        stop.set()
        page.join(3.0)
        if page.error:
            raise TrepError(f"the bench's pad client failed: {page.error}")
        health = console.get("/api/health")
    ticks = after["loop_tick"] - before["loop_tick"]
    tick_h, late_h = hist1["tick"] - hist0["tick"], hist1["late"] - hist0["late"]
    work_h = hist1["work"] - hist0["work"]
    lat = [v for k, v in ages.items() if k > 0]
    span = (tel_times[-1] - tel_times[0]) if len(tel_times) > 1 else 0.0
    return {
        "loop_hz": ticks / (t_after - before["_t"]),
        "period_jitter_p99_us": hist_percentile(late_h, 99),
        "period_jitter_max_us": hist_percentile(late_h, 100),
        "overrun_ratio": (after["overruns"] - before["overruns"]) / max(ticks, 1),
        "tick_p99_us": hist_percentile(tick_h, 99),
        "tick_median_us": hist_percentile(tick_h, 50),
        "tick_max_us": hist_percentile(tick_h, 100),
        "timed_ticks": int(tick_h.sum()),
        "period_work_p99_us": hist_percentile(work_h, 99),  # requests, input, then the tick
        "input_to_command_p99_ms": float(np.percentile(lat, 99)) if lat else float("nan"),
        "input_to_command_median_ms": float(np.median(lat)) if lat else float("nan"),
        "telemetry_hz": (len(tel_times) - 1) / span if span > 0 else 0.0,
        "startup_s": startup,
        "recording_lost_ticks": health["recording"]["lost_ticks"],
        "recording_error": health["recording"]["error"],
        "live_seconds": seconds,
        "cpu_steal_ratio": steal,
    }


def run_bench(
    seconds: float,
    replay_minutes: float,
    progress: Progress,
    compare_minutes: float = 1.0,
    replay_runs: int = 3,
    phantom_seconds: float = 20.0,
    calibration_seconds: float = 90.0,
) -> dict[str, Any]:
    from server.control.tick import warm_up

    progress("machine: " + ", ".join(f"{k} {v}" for k, v in machine().items()))
    result: dict[str, Any] = {"machine": machine()}
    steal0 = cpu_steal()
    result["compile_s"] = warm_up()  # the cache warm before anything is timed
    progress("controllers: SC vs DLS vs inverse Jacobian through the singularity…")
    result["controllers"] = bench_controllers()
    progress("tick: the cost of each piece…")
    result["tick_pieces_us"] = tick_pieces()
    progress(f"replay: {replay_minutes:g} min of operator input, whole processes…")
    result.update(bench_replay(replay_minutes, replay_runs, progress, mujoco_step_us))
    result.update(bench_compare(compare_minutes, progress))
    result.update(bench_sweep(compare_minutes, progress))
    result.update(bench_phantom(phantom_seconds, progress))
    progress("identify: a calibration run on the testbed-like truth, fitted…")
    result.update(bench_identify(progress, calibration_seconds, phantom_seconds))
    result.update(bench_render(progress))
    result["offline_cpu_steal_ratio"] = steal_ratio(steal0, cpu_steal())
    result.update(bench_live(seconds, progress))
    result.update(bench_phantom_live(seconds, progress))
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
    pieces = r["tick_pieces_us"]
    lines += [
        "",
        "a tick, piece by piece (µs, compiled, in process): "
        + ", ".join(f"{k} {v:.2f}" for k, v in pieces.items()),
        f"replay: {r['replay_sim_s']:.0f} s of input in {r['replay_wall_s']:.2f} s (median of "
        f"{len(r['replay_wall_s_runs'])} whole processes); MuJoCo alone steps at "
        f"{r['mujoco_step_us']:.2f} µs ({r['mujoco_rtf']:.0f}x real time): the replay runs at "
        f"{100 * r['replay_vs_mujoco']:.0f} % of it; a process on 1 s of input takes "
        f"{r['replay_fixed_s']:.2f} s, each further sim second runs at "
        f"{r['replay_marginal_rtf']:.0f}x",
        f"compare: all presets on {r['compare_input_s']:.0f} s of input in "
        f"{r['compare_wall_s']:.1f} s against {r['compare_singles_wall_s']:.1f} s of single "
        f"replays; compile cache {r['compile_s']:.2f} s",
        f"slowest preset: {r['replay_rtf_min_preset']} at {r['replay_rtf_min']:.0f}x "
        f"({100 * r['replay_min_vs_mujoco']:.0f} % of MuJoCo's own rate); sweep: "
        f"{r['sweep_cells_per_s'][1]:.2f} cells/s on 1 worker, {r['sweep_cells_per_s'][2]:.2f} "
        f"on 2",
        f"live {r['live_seconds']:g} s with a 60 Hz pad client and recording on, over "
        f"{r['timed_ticks']} ticks: tick median {r['tick_median_us']:.0f} µs, max "
        f"{r['tick_max_us']:.0f} µs; the period's whole work p99 "
        f"{r['period_work_p99_us']:.0f} µs; jitter max {r['period_jitter_max_us']:.0f} µs; "
        f"input→command median {r['input_to_command_median_ms']:.2f} ms; recording lost "
        f"{r['recording_lost_ticks']} ticks",
        f"phantom (SPEC §12): worst {r['predict_worst_preset']} (tip p95 "
        f"{r['predict_tip_err_p95_mm']:.3f} mm, x_b p95 {r['predict_x_b_err_p95_mm']:.4f} mm); "
        f"feeding noise into motion: worst {r['predict_noisy_worst_preset']} "
        f"({r['predict_tip_err_p95_noisy_mm']:.3f} mm); band coverage worst "
        f"{r['predict_band_worst_preset']} ({100 * r['predict_band_coverage']:.1f} %), width "
        f"under sc p95 {r['predict_band_sc_p95_mm']:.3f} mm; "
        f"live at an 8 s round trip: worker {100 * (r['phantom_cpu_share_8s'] or 0):.0f} % of "
        f"a core (its band's ensemble {100 * (r['phantom_ensemble_cpu_share_8s'] or 0):.0f} %), "
        f"re-synced {r['phantom_resync_hz']:.1f}/s, tip p95 "
        f"{r['phantom_live_tip_p95_mm']:.3f} mm, loop overruns {r['overrun_ratio_linked_8s']:.5f}",
        f"the reach task at a 6 s round trip: {r['delay_task_ratio']:.2f}x its time at no delay "
        f"with the phantom, {r['delay_task_ratio_move_and_wait']:.2f}x by move-and-wait",
        f"CPU stolen by the hypervisor: {100 * r['offline_cpu_steal_ratio']:.1f} % offline, "
        f"{100 * r['cpu_steal_ratio']:.1f} % live",
    ]
    return "\n".join(lines)
