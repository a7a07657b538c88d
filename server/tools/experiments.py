"""`trep experiments`: the paper's experiments (its §5, Figs 5–9), headless on the sim.

Each experiment replays a shipped stick input through a few presets, draws one
PNG in the paper's layout (joint angles, joint velocities, base deflection over
time) and contributes measured numbers to a Markdown report.  The numbers come
from server/tools/analysis.py, the same code the test suite asserts with.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from server.inputfile import InputTrack, read_input_csv
from server.tools.analysis import (
    Log,
    direction_error_deg,
    direction_error_series,
    joint_travel,
    max_joint_speed,
    mean_joint_speed,
    peak_deflection,
    release_time,
    settle_time,
)
from server.tools.inputs import LOCUS_RELEASE_S, SINGULARITY, track_from_segments
from server.tools.replay import make_config, run_replay

log = logging.getLogger(__name__)

DATA = Path(__file__).with_name("data")
PAPER_INPUT = DATA / "paper-input.csv"
Z = (0.0, 0.0, 0.0, 0.0)
APPROACH = [(0.2, Z, False), (2.5, (0.5, -0.6, 0.0, 0.0), True), (0.3, Z, False)]
APPROACH_START = "sim.q0=[1.2, 0.9, 1.5707963267948966, 0.0]"
ASYMMETRIC_START = "sim.q0=[1.5707963267948966, 0.0, 1.9, -0.9]"
DEFLECTED = [(4.0, Z, True), (0.2, Z, False)]

Progress = Callable[[str], None]


@dataclass
class Run:
    label: str
    preset: str
    track: InputTrack
    overrides: Sequence[str] = ()
    log: Log | None = None


@dataclass
class Result:
    title: str
    figure: str
    rows: list[tuple[str, str]] = field(default_factory=list)  # (quantity, value)
    text: str = ""


def _replay(run: Run) -> Log:
    cfg = make_config(run.preset, list(run.overrides))
    run.log = Log(run_replay(run.track, cfg), links_u=cfg.links_u)
    return run.log


# -- plotting -------------------------------------------------------------------------


def _figure(runs: Sequence[Run], arms: str, title: str, path: Path, extra_row=None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    nrows = 3 + (extra_row is not None)
    fig, axes = plt.subplots(
        nrows, len(runs), figsize=(4.2 * len(runs), 2.3 * nrows), sharex="col", squeeze=False
    )
    ymax = max(peak_deflection(r.log) for r in runs) * 1e3 * 1.1 or 1.0
    colours = {
        "u1": "tab:blue",
        "u2": "tab:orange",
        "u3": "tab:purple",
        "l1": "tab:green",
        "l2": "tab:red",
    }
    for c, run in enumerate(runs):
        lg = run.log
        joints = [a + j for a in arms for j in ("123" if a == "u" and lg.links_u == 3 else "12")]
        ax = axes[0][c]
        for j in joints:
            ax.plot(lg.t, np.degrees(lg[f"q_{j}"]), colours[j], lw=1, label=f"θ{j}")
        ax.set_title(run.label, fontsize=10)
        ax = axes[1][c]
        for j in joints:
            ax.plot(lg.t, lg[f"dq_{j}"], colours[j], lw=1, label=f"θ̇{j}")
        ax = axes[2][c]
        ax.plot(lg.t, lg.x_b * 1e3, "k", lw=1, label="x_b (true)")
        ax.plot(lg.t, lg.defl_meas * 1e3, color="0.6", lw=0.6, label="strain gauge")
        ax.set_ylim(-ymax, ymax)
        if extra_row is not None:
            extra_row(axes[3][c], run)
        axes[-1][c].set_xlabel("time [s]")
    for r, name in enumerate(
        ["joint angle [deg]", "joint velocity [rad/s]", "base deflection [mm]"]
    ):
        axes[r][0].set_ylabel(name)
    for ax in axes.flat:
        ax.grid(True, lw=0.3)
    for r in range(nrows):
        axes[r][-1].legend(fontsize=7, loc="upper right")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _det_sigma_row(ax, run: Run) -> None:
    lg = run.log
    ax.plot(lg.t, lg.det_j_u * 1e2, "tab:purple", lw=1, label="det J ×100 [m²]")
    ax.plot(lg.t, lg.sigma_u, "k", lw=1, label="σ")
    ax.fill_between(
        lg.t, -1.2, 1.2, where=lg.mismatch_u > 0, color="tab:red", alpha=0.2, label="sign mismatch"
    )
    ax.set_ylabel("det J, σ")


def _direction_row(ax, run: Run) -> None:
    lg = run.log
    err = direction_error_series(lg, sc_sign=run.preset == "sc")
    ax.plot(lg.t, err, "tab:red", lw=1, label="tip direction error")
    ax.set_ylim(0, 180)
    ax.set_ylabel("direction error [deg]")


# -- the experiments ------------------------------------------------------------------


def exp_single_reactionless(out: Path, progress: Progress) -> Result:
    track = read_input_csv(PAPER_INPUT)
    runs = [
        Run("SC, no compensation", "sc", track),
        Run("single-arm reactionless", "reactionless-single", track),
    ]
    for r in runs:
        progress(f"  {r.label}")
        _replay(r)
    sing = Run(
        "reactionless, through θ2 = 0", "reactionless-single", track_from_segments(SINGULARITY)
    )
    progress(f"  {sing.label}")
    _replay(sing)
    sc_sing = Run("sc", "sc", track_from_segments(SINGULARITY))
    _replay(sc_sing)
    _figure(
        [*runs, sing],
        "u",
        "Single-arm reactionless motion (paper Fig. 5)",
        out / "fig5-single-reactionless.png",
    )
    sc, rl = runs[0].log, runs[1].log
    crossings = int(np.sum(sing.log.q_u2[1:] * sing.log.q_u2[:-1] < 0))
    ratio = peak_deflection(rl, 0, LOCUS_RELEASE_S) / peak_deflection(sc, 0, LOCUS_RELEASE_S)
    return Result(
        "Single-arm reactionless motion (paper §5.1, Fig. 5)",
        "fig5-single-reactionless.png",
        [
            ("peak base deflection, SC", f"{1e3 * peak_deflection(sc, 0, LOCUS_RELEASE_S):.3f} mm"),
            (
                "peak base deflection, reactionless",
                f"{1e3 * peak_deflection(rl, 0, LOCUS_RELEASE_S):.4f} mm",
            ),
            ("ratio (target ≤ 5 %)", f"{100 * ratio:.1f} %"),
            ("upper-arm joint travel, reactionless", f"{joint_travel(rl, 'u'):.2f} rad"),
            ("θ2 = 0 crossings on the singularity input", f"{crossings}"),
            (
                "peak deflection through the singularity vs SC",
                f"{100 * peak_deflection(sing.log) / peak_deflection(sc_sing.log):.1f} %",
            ),
        ],
        "The tip no longer follows the operator exactly (one degree of freedom is "
        "left), but the base stays quiet, and the arm passes the stretched "
        "singularity smoothly.",
    )


def exp_dual(out: Path, progress: Progress) -> Result:
    track = read_input_csv(PAPER_INPUT)
    runs = [
        Run("dual reactionless", "reactionless-dual", track),
        Run("symmetric", "symmetric", track),
        Run("dual reactionless, asymmetric start", "reactionless-dual", track, [ASYMMETRIC_START]),
        Run("symmetric, asymmetric start", "symmetric", track, [ASYMMETRIC_START]),
    ]
    sc = Run("sc", "sc", track)
    sc_asym = Run("sc asym", "sc", track, [ASYMMETRIC_START])
    for r in [*runs, sc, sc_asym]:
        progress(f"  {r.label}")
        _replay(r)
    _figure(
        runs,
        "ul",
        "Dual-arm reactionless vs symmetric motion (paper Figs. 6, 7)",
        out / "fig6-7-dual-vs-symmetric.png",
    )
    p = [peak_deflection(r.log, 0, LOCUS_RELEASE_S) for r in runs]
    p_sc = peak_deflection(sc.log, 0, LOCUS_RELEASE_S)
    p_sc_a = peak_deflection(sc_asym.log, 0, LOCUS_RELEASE_S)
    return Result(
        "Dual-arm reactionless vs symmetric motion (paper §5.2, Figs. 6, 7)",
        "fig6-7-dual-vs-symmetric.png",
        [
            ("peak deflection vs SC, dual reactionless (home start)", f"{100 * p[0] / p_sc:.1f} %"),
            ("peak deflection vs SC, symmetric (home start)", f"{100 * p[1] / p_sc:.2g} %"),
            (
                "peak deflection vs SC, dual reactionless (asymmetric start)",
                f"{100 * p[2] / p_sc_a:.1f} %",
            ),
            ("peak deflection vs SC, symmetric (asymmetric start)", f"{100 * p[3] / p_sc_a:.0f} %"),
            (
                "lower-arm joint travel, dual / symmetric",
                f"{joint_travel(runs[0].log, 'l'):.2f} / {joint_travel(runs[1].log, 'l'):.2f} rad",
            ),
        ],
        "Symmetric motion cancels the reaction only when the arms start mirrored; the "
        "reactionless law does not need that, and moves the lower arm less.",
    )


def exp_sc(out: Path, progress: Progress) -> Result:
    run = Run("SC through the singularity", "sc", track_from_segments(SINGULARITY))
    progress(f"  {run.label}")
    _replay(run)
    _figure(
        [run],
        "u",
        "SC from the singular home posture (paper §5.3)",
        out / "fig8-sc-singularity.png",
        extra_row=_det_sigma_row,
    )
    lg = run.log
    err = direction_error_deg(lg, sc_sign=True)
    return Result(
        "SC from the singular home posture through the singularity (paper §5.3)",
        "fig8-sc-singularity.png",
        [
            ("tip direction error, p99 / max", f"{np.percentile(err, 99):.4f}° / {err.max():.4f}°"),
            ("max joint speed (limit 3 rad/s)", f"{max_joint_speed(lg):.2f} rad/s"),
            ("ticks with the latched sign mismatching", f"{int(lg.mismatch_u.sum())}"),
            ("σ changes (only at releases)", f"{int(np.sum(np.diff(lg.sigma_u) != 0))}"),
            ("peak base deflection", f"{1e3 * peak_deflection(lg):.3f} mm"),
        ],
        "The arm leaves the stretched home posture (det J = 0) on σ = +1, passes "
        "θ2 = 0 on the held sign (the tip then moves against the stick: shaded), and "
        "takes the new sign when the operator re-presses.",
    )


def exp_methods(out: Path, progress: Progress) -> Result:
    track = track_from_segments(APPROACH)
    runs = [Run(f"{name}", name, track, [APPROACH_START]) for name in ("sc", "dls", "jinv")]
    for r in runs:
        progress(f"  {r.label}")
        _replay(r)
    _figure(
        runs,
        "u",
        "SC vs DLS vs inverse Jacobian approaching the singularity",
        out / "fig-sc-dls-jinv.png",
        extra_row=_direction_row,
    )
    rows = []
    for r in runs:
        err = direction_error_deg(r.log, sc_sign=r.preset == "sc")
        rows.append(
            (
                f"{r.preset}: direction error p99 / median, peak joint speed, peak deflection",
                f"{np.percentile(err, 99):.3g}° / {np.median(err):.3g}°, "
                f"{max_joint_speed(r.log):.2f} rad/s, "
                f"{1e3 * peak_deflection(r.log):.2f} mm",
            )
        )
    return Result(
        "SC vs DLS vs inverse Jacobian through the singularity",
        "fig-sc-dls-jinv.png",
        rows,
        "Same stick input from a bent posture toward the stretched one: SC keeps "
        "the direction; DLS slows down and drifts off it; the inverse Jacobian "
        "saturates at its clamp and loses it, shaking the base.",
    )


def exp_vs(out: Path, progress: Progress) -> Result:
    track = read_input_csv(PAPER_INPUT)
    runs = [
        Run("no suppression (sc)", "sc", track),
        Run("upper arm suppresses (vs-upper)", "vs-upper", track),
        Run("lower arm suppresses (vs-lower)", "vs-lower", track),
    ]
    for r in runs:
        progress(f"  {r.label}")
        _replay(r)
    laws = [
        Run(
            f"{law} law, deflected base",
            "vs-upper",
            track_from_segments(DEFLECTED),
            ["sim.x_b0=0.0002", f'vs.law="{law}"'],
        )
        for law in ("momentum", "paper")
    ]
    for r in laws:
        progress(f"  {r.label}")
        _replay(r)
    _figure(
        runs + laws,
        "ul",
        "Vibration suppression vs none (paper Figs. 8, 9)",
        out / "fig9-vibration-suppression.png",
    )
    sc = runs[0].log
    t_rel = release_time(sc, LOCUS_RELEASE_S)
    end = float(sc.t[sc.deadman == 1][-1])
    _, s_sc = settle_time(sc, t_rel, end)
    rows = [("settle to 5 %, no suppression", f"{s_sc:.2f} s (free decay ≈ 6.7 s)")]
    for r, arm in zip(runs[1:], "ul", strict=True):
        amp, s = settle_time(r.log, t_rel, end)
        rows.append(
            (
                f"settle to 5 %, {r.preset} (target ≤ 0.6 s)",
                f"{s:.3f} s, {s_sc / s:.1f}× faster; amplitude {1e3 * amp:.3f} mm; "
                f"arm at the end {mean_joint_speed(r.log, end - 1, end, arm):.1e} rad/s",
            )
        )
    for r in laws:
        _, s = settle_time(r.log, 0.0, 4.0, lookback=0.0)
        rows.append(
            (
                f"{r.label}: settle, arm speed over the last second",
                f"{s:.2f} s, {mean_joint_speed(r.log, 3.0, 4.0, 'u'):.3f} rad/s",
            )
        )
    return Result(
        "Vibration suppression vs none (paper §5.4, Figs. 8, 9)",
        "fig9-vibration-suppression.png",
        rows,
        "After the manoeuvre the base rings for seconds; an arm suppressing it "
        "settles it in about half a second and stops.  The paper's "
        "acceleration-level law, engaged on an already deflected base, settles "
        "it too but leaves its arm drifting at constant speed.",
    )


EXPERIMENTS: list[tuple[str, Callable[[Path, Progress], Result]]] = [
    ("single-arm reactionless", exp_single_reactionless),
    ("dual-arm reactionless vs symmetric", exp_dual),
    ("SC through the singularity", exp_sc),
    ("SC vs DLS vs inverse Jacobian", exp_methods),
    ("vibration suppression vs none", exp_vs),
]


def run_experiments(
    out: Path, progress: Progress, todo: Sequence[tuple[str, Callable[[Path, Progress], Result]]]
) -> Path:
    """The experiments `todo` (the paper's are EXPERIMENTS), each's figure in `out` and
    one report of them all."""
    out.mkdir(parents=True, exist_ok=True)
    results = []
    for i, (name, fn) in enumerate(todo, start=1):
        progress(f"[{i}/{len(todo)}] {name}")
        results.append(fn(out, progress))
    report = out / "report.md"
    report.write_text(_markdown(results), encoding="utf-8")
    return report


def _markdown(results: Sequence[Result]) -> str:
    lines = [
        "# The paper's experiments, reproduced on the sim plant",
        "",
        "Generated by `trep experiments`: stick inputs `server/tools/data/paper-input.csv` "
        "(the manoeuvre) and the singularity demo, sim defaults (25 Hz servos, "
        "sensor noise, limits) on.  Numbers are measured from the replay logs.",
        "",
    ]
    for r in results:
        lines += [
            f"## {r.title}",
            "",
            r.text,
            "",
            f"![{r.title}]({r.figure})",
            "",
            "| quantity | measured |",
            "|---|---|",
        ]
        lines += [f"| {q} | {v} |" for q, v in r.rows]
        lines.append("")
    return "\n".join(lines)
