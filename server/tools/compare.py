"""`trep compare` (SPEC §8.1): one operator input replayed under several presets at
once, side by side.

Each preset runs `run_replay` in a worker process (spawned: a caller may have
threads, and a fork copies their locks; each worker loads the compiled tick once
and takes preset after preset), writes its state log
`DIR/<preset>.csv` and returns its figures (`figures.Figures`, accumulated as the
replay runs; `analysis.summary` measures a `trep replay` log with the same, so the
two agree exactly).  The parent writes
`DIR/summary.json`, `DIR/report.md` and two plots, one line per preset.

A recording's input is replayed alone under each preset, throughout (its own mode
changes, e-stops and resets are not applied: the preset is what is compared), so
each preset's figures equal `trep replay --events ignore --preset P`'s.
"""

from __future__ import annotations

import json
import logging
import multiprocessing as mp
import os
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

import numpy as np

from server.control.modes import PRESETS, preset, presets_for
from server.errors import ConfigError, TrepError
from server.inputfile import InputTrack
from server.merit import FOLLOWED_FRAC, followed
from server.recording.as_csv import StateCsvWriter
from server.signals import ROW_COLUMNS
from server.tools.figures import Figures
from server.tools.replay import SC_METHODS, make_config, stream_replay

log = logging.getLogger(__name__)

Progress = Callable[[str], None]
FIGURES = (
    "base_peak_m",
    "base_rms_m",
    "settle_s",
    "tip_dir_err_p99_deg",
    "dq_max",
    "stall_ticks",
    "mismatch_ticks",
    "tip_path_m",
    "followed",
    "wall_s",
)
PLOT_EVERY = 10  # ticks between plotted samples (100 Hz at 1 kHz)


def parse_presets(text: str, links_u: int = 2) -> list[str]:
    """'all' (the model's presets), or a comma-separated list of known presets (each
    once) that the model offers (`links_u`: its upper arm's links)."""
    offered = presets_for(links_u)
    if text.strip() == "all":
        return list(offered)
    names = [n.strip() for n in text.split(",") if n.strip()]
    unknown = [n for n in names if n not in PRESETS]
    if unknown or not names:
        raise ConfigError(
            f"unknown preset(s) {', '.join(unknown) or '(none given)'}; known presets: "
            f"{', '.join(offered)} (or 'all')"
        )
    for n in names:
        preset(n, links_u)  # another model's: refused, naming this model's
    if len(set(names)) != len(names):
        raise ConfigError(f"a preset is named twice in '{text}'")
    return names


def prepare_out(out: Path, force: bool) -> None:
    """The output folder: made if missing; an existing one must be empty unless forced."""
    if out.exists() and not out.is_dir():
        raise TrepError(f"--out {out} is a file, not a folder")
    if out.is_dir() and any(out.iterdir()) and not force:
        raise TrepError(f"--out {out} is not empty; choose another folder or add --force")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise TrepError(f"cannot make the output folder {out}: {exc.strerror}") from None


def _one(preset: str, track: InputTrack, overrides: Sequence[str], out: Path) -> dict[str, Any]:
    """A worker: one preset's replay, its CSV, its figures (accumulated as it runs: no
    whole log in memory) and a thinned series for the plots."""
    t0 = time.perf_counter()
    cfg = make_config(preset, overrides)
    figs = Figures(cfg.links_u, sc_sign=cfg.upper.ik in SC_METHODS)
    cols = [ROW_COLUMNS.index(c) for c in ("t", "x_b", "ee_u_x", "ee_u_y", "ee_l_x", "ee_l_y")]
    thin: list[np.ndarray] = []
    seen = [0]

    def tap(rows: np.ndarray) -> None:
        figs.add(rows)
        first = -seen[0] % PLOT_EVERY  # every PLOT_EVERY-th tick of the whole replay
        thin.append(rows[first::PLOT_EVERY][:, cols].copy())
        seen[0] += len(rows)

    writer = StateCsvWriter(out / f"{preset}.csv", cfg.links_u).start()
    try:
        # the presets' own modes throughout: the recording's mode changes are not applied
        stream_replay(track, cfg, writer, events=False, tap=tap)
        writer.finish()
    except BaseException:
        writer.abort()
        raise
    series = np.concatenate(thin)
    return {
        "preset": preset,
        **figs.finish(),
        "wall_s": time.perf_counter() - t0,
        "_series": {
            "t": series[:, 0],
            "x_b": series[:, 1],
            "ee_u": series[:, 2:4],
            "ee_l": series[:, 4:6],
        },
    }


def run_compare(
    track: InputTrack,
    presets: Sequence[str],
    out: Path,
    overrides: Sequence[str] = (),
    jobs: int | None = None,
    progress: Progress | None = None,
) -> list[dict[str, Any]]:
    """Replay `track` under each preset in parallel; writes the folder's files and
    returns the summary (in the order of `presets`)."""
    from server.control.tick import warm_up

    say = progress or (lambda _m: None)
    for p in presets:
        make_config(p, overrides)  # a bad --set fails here, before any work
    jobs = max(1, min(jobs or os.cpu_count() or 1, len(presets)))
    t0 = time.perf_counter()
    results: dict[str, dict[str, Any]] = {}
    say(f"compare: {len(presets)} presets on {jobs} process(es), {track.duration:.1f} s of input")
    ctx = mp.get_context("spawn")
    with ProcessPoolExecutor(max_workers=jobs, mp_context=ctx, initializer=warm_up) as pool:
        futures = {pool.submit(_one, p, track, tuple(overrides), out): p for p in presets}
        _plotting()  # matplotlib's import while the workers run
        for fut in as_completed(futures):
            r = fut.result()
            results[r["preset"]] = r
            say(f"compare: {len(results)}/{len(presets)} done ({r['preset']}, {r['wall_s']:.1f} s)")
    ordered = [results[p] for p in presets]
    for r, ok in zip(ordered, followed([r["tip_path_m"] for r in ordered]), strict=True):
        r["followed"] = ok
    series = {r["preset"]: r.pop("_series") for r in ordered}
    _write(out, track, ordered, series, overrides, time.perf_counter() - t0)
    return ordered


def _plotting():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _write(out, track, rows, series, overrides, wall: float) -> None:
    (out / "summary.json").write_text(json.dumps(rows, indent=2, default=float) + "\n")
    plt = _plotting()
    fig, ax = plt.subplots(figsize=(9, 4.5), dpi=110)
    for name, s in series.items():
        ax.plot(s["t"], 1e3 * s["x_b"], lw=0.9, label=name)
    ax.set(xlabel="t [s]", ylabel="x_b [mm]", title="Base deflection (true)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, ncol=3)
    fig.tight_layout()
    fig.savefig(out / "base_deflection.png")
    plt.close(fig)
    fig, (au, al) = plt.subplots(1, 2, figsize=(10, 5), dpi=110)
    for name, s in series.items():
        au.plot(s["ee_u"][:, 0] * 1e3, s["ee_u"][:, 1] * 1e3, lw=0.9, label=name)
        al.plot(s["ee_l"][:, 0] * 1e3, s["ee_l"][:, 1] * 1e3, lw=0.9, label=name)
    for a, arm in ((au, "upper"), (al, "lower")):
        a.set(xlabel="x [mm]", ylabel="y [mm]", title=f"{arm} arm tip path (base frame)")
        a.set_aspect("equal", adjustable="datalim")
        a.grid(alpha=0.3)
    au.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "tip_paths.png")
    plt.close(fig)
    (out / "report.md").write_text(_report(track, rows, overrides, wall))
    (out / "report.html").write_text(_report_html(track, rows, overrides, wall))


def _cell(v: Any, scale: float = 1.0, fmt: str = ".3g") -> str:
    return "—" if v is None else format(v * scale, fmt)


def _followed_note(rows: list[dict[str, Any]]) -> str:
    names = ", ".join(r["preset"] for r in rows if not r["followed"])
    return (
        f"**Did not follow the stick: {names}.** Their tips travelled under "
        f"{FOLLOWED_FRAC:.0%} of the longest tip path of this run (they stalled), so a "
        "quiet base there means nothing."
    )


def _report(track: InputTrack, rows: list[dict[str, Any]], overrides, wall: float) -> str:
    lines = [
        "# Preset comparison",
        "",
        f"One operator input ({track.duration:.1f} s) replayed headless on the sim plant "
        f"under {len(rows)} presets, in {wall:.1f} s"
        + (f", with `--set {' '.join(overrides)}`" if overrides else "")
        + ". Servo bandwidth, sensor noise and limits are the model's defaults.",
        "",
        "| preset | base peak [mm] | base RMS [mm] | settle after last release [s] | "
        "tip direction error p99 [°] | peak joint speed [rad/s] | stall ticks | "
        "mismatch ticks | tip path [mm] | followed the stick | wall [s] |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| `{r['preset']}` "
            f"| {_cell(r['base_peak_m'], 1e3)} | {_cell(r['base_rms_m'], 1e3)} "
            f"| {_cell(r['settle_s'])} | {_cell(r['tip_dir_err_p99_deg'])} "
            f"| {_cell(r['dq_max'])} | {r['stall_ticks']} | {r['mismatch_ticks']} "
            f"| {_cell(r['tip_path_m'], 1e3)} | {'yes' if r['followed'] else '**no**'} "
            f"| {r['wall_s']:.2f} |"
        )
    lines += ["", _followed_note(rows)] if not all(r["followed"] for r in rows) else []
    lines += [
        "",
        "- settle: from the last release of the stick until |x_b| stays below 5 % of the "
        "vibration at release; — where it did not settle before the input ended.",
        "- tip direction error: the angle between the commanded tip velocity and the "
        "operator's (for SC, its promise σ·sgn(det J)·u), over the ticks the upper arm "
        "was commanded and moved.",
        "- each preset's log is `<preset>.csv` here, the same as `trep replay INPUT "
        "--preset <preset>` writes.",
        "",
        "![base deflection](base_deflection.png)",
        "",
        "![tip paths](tip_paths.png)",
        "",
    ]
    return "\n".join(lines)


def _report_html(track: InputTrack, rows: list[dict[str, Any]], overrides, wall: float) -> str:
    """The same report for a browser (the console links to it): no script, no CDN."""
    import html

    head = (
        "preset",
        "base peak [mm]",
        "base RMS [mm]",
        "settle after last release [s]",
        "tip direction error p99 [°]",
        "peak joint speed [rad/s]",
        "stall ticks",
        "mismatch ticks",
        "tip path [mm]",
        "followed the stick",
        "wall [s]",
    )
    cells = [
        (
            r["preset"],
            _cell(r["base_peak_m"], 1e3),
            _cell(r["base_rms_m"], 1e3),
            _cell(r["settle_s"]),
            _cell(r["tip_dir_err_p99_deg"]),
            _cell(r["dq_max"]),
            r["stall_ticks"],
            r["mismatch_ticks"],
            _cell(r["tip_path_m"], 1e3),
            "yes" if r["followed"] else "NO",
            f"{r['wall_s']:.2f}",
        )
        for r in rows
    ]
    body = "".join(
        "<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in row) + "</tr>" for row in cells
    )
    sets = f", with --set {html.escape(' '.join(overrides))}" if overrides else ""
    stalled = (
        ""
        if all(r["followed"] for r in rows)
        else f"<p>{html.escape(_followed_note(rows).replace('**', ''))}</p>"
    )
    return (
        "<!doctype html><meta charset=utf-8><title>Preset comparison</title>"
        "<style>body{font:14px system-ui,sans-serif;margin:2em;color:#111}"
        "table{border-collapse:collapse}td,th{border:1px solid #999;padding:4px 8px;"
        "text-align:right}td:first-child{text-align:left;font-family:monospace}"
        "img{max-width:100%}</style>"
        f"<h1>Preset comparison</h1><p>One operator input ({track.duration:.1f} s) replayed "
        f"headless on the sim plant under {len(rows)} presets in {wall:.1f} s{sets}. "
        "Settle: from the last release until |x_b| stays below 5 % of the vibration at "
        "release (— : not before the input ended).</p>"
        f"<table><tr>{''.join(f'<th>{h}</th>' for h in head)}</tr>{body}</table>"
        f"{stalled}"
        '<p><a href="summary.json">summary.json</a> · <a href="report.md">report.md</a></p>'
        '<img src="base_deflection.png" alt="base deflection per preset">'
        '<img src="tip_paths.png" alt="tip paths per preset">'
    )
