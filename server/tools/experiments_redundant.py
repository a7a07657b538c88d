"""`trep experiments --model redundant`: the 3-link arm's experiments (SPEC §2.6, §4.5;
Hishinuma & Nenchev 2006), after the paper's (server/tools/experiments.py), in the
same layout and report."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from server.inputfile import read_input_csv
from server.tools.analysis import (
    direction_error_deg,
    direction_error_series,
    max_joint_speed,
    mean_joint_speed,
    peak_deflection,
    release_time,
    settle_time,
)
from server.tools.experiments import (
    PAPER_INPUT,
    Progress,
    Result,
    Run,
    Z,
    _figure,
    _replay,
)
from server.tools.inputs import LOCUS_RELEASE_S, track_from_segments

REDUNDANT = "sim.model_path=" + str(Path(__file__).parents[1] / "plant" / "trep-redundant.xml")
BENT_3 = "sim.q0=[1.9, 1.2, -1.6, 1.5707963267948966, 0.0]"  # well away from singularities
NEAR_ALGORITHMIC = "sim.q0=[1.5707963267948966, 0.5, 0.9, 1.5707963267948966, 0.0]"
ALGORITHMIC_CROSSING = [(0.3, Z, False), (2.5, (0.0, -0.8, 0.0, 0.0), True), (0.3, Z, False)]
HELD_2MM = [(8.0, Z, True), (0.2, Z, False)]  # deadman held, stick released
LOWER_DRIVEN = [
    (0.3, Z, False),
    (1.2, (0.0, 0.0, 0.7, 0.0), True),  # right stick: the lower arm's tip
    (1.2, (0.0, 0.0, 0.0, -0.7), True),
    (1.2, (0.0, 0.0, -0.7, 0.5), True),
    (3.0, Z, True),
    (0.2, Z, False),
]
LOWER_RELEASE_S = 3.9


def _det_e_row(ax, run: Run) -> None:
    lg = run.log
    ax.plot(lg.t, lg.det_je_u * 1e4, "tab:purple", lw=1, label="det J_e ×10⁴ [kg m³]")
    ax.plot(lg.t, lg.sigma_u, "k", lw=1, label="σ")
    ax.fill_between(
        lg.t, -1.2, 1.2, where=lg.mismatch_u > 0, color="tab:red", alpha=0.2, label="sign mismatch"
    )
    ax.set_ylabel("det J_e, σ")


def exp_redundant_locus(out: Path, progress: Progress) -> Result:
    track = read_input_csv(PAPER_INPUT)
    runs = [
        Run("3-link, tip by pinv (redundant-free)", "redundant-free", track, [REDUNDANT]),
        Run("3-link, SC-e (redundant-reactionless)", "redundant-reactionless", track, [REDUNDANT]),
    ]
    for r in runs:
        progress(f"  {r.label}")
        _replay(r)
    _figure(
        runs,
        "u",
        "The paper's locus by the 3-link arm's tip",
        out / "fig-redundant-locus.png",
        extra_row=_det_e_row,
    )
    free, rl = (r.log for r in runs)
    p_free = peak_deflection(free, 0, LOCUS_RELEASE_S)
    p_rl = peak_deflection(rl, 0, LOCUS_RELEASE_S)
    kinds = np.bincount(rl.sing_u.astype(int), minlength=3)
    err = direction_error_deg(rl, sc_sign=True)
    return Result(
        "The redundant arm: the paper's locus by the tip, reactionless (SPEC §4.5)",
        "fig-redundant-locus.png",
        [
            ("peak base deflection, redundant-free", f"{1e3 * p_free:.3f} mm"),
            ("peak base deflection, redundant-reactionless", f"{1e3 * p_rl:.4f} mm"),
            ("redundant ratio (aim ≤ 5 %)", f"{100 * p_rl / p_free:.1f} %"),
            (
                "tip direction error median / p99, SC-e (p99: the ticks by the stretched start)",
                f"{np.median(err):.3f}° / {np.percentile(err, 99):.1f}°",
            ),
            ("ticks near a kinematic / algorithmic singularity", f"{kinds[1]} / {kinds[2]}"),
            ("max joint speed (limit 3 rad/s)", f"{max_joint_speed(rl):.2f} rad/s"),
        ],
        "One spare joint buys both: the tip follows the stick (up to the sign, as SC "
        "promises) and the arm's coupling momentum stays zero, so the base hardly moves, "
        "where the pseudo-inverse, tip only, shakes it.",
    )


def exp_redundant_algorithmic(out: Path, progress: Progress) -> Result:
    track = track_from_segments(ALGORITHMIC_CROSSING)
    runs = [
        Run(
            f"SC-e, latch {w}",
            "redundant-reactionless",
            track,
            [REDUNDANT, NEAR_ALGORITHMIC, f"upper.latch={'true' if w == 'on' else 'false'}"],
        )
        for w in ("on", "off")
    ]
    for r in runs:
        progress(f"  {r.label}")
        _replay(r)
    _figure(
        runs,
        "u",
        "An algorithmic singularity (det J_e = 0) crossed with and without the latch",
        out / "fig-redundant-algorithmic.png",
        extra_row=_det_e_row,
    )
    rows = []
    for r in runs:
        lg = r.log
        on = np.hypot(lg.cmd_u_x, lg.cmd_u_y) > 0
        d = lg.det_je_u
        crossings = int(np.sum((np.sign(d[1:]) != np.sign(d[:-1])) & on[1:]))
        against = direction_error_series(lg, sc_sign=False)
        flips, at = int(np.sum(np.diff(lg.sigma_u) != 0)), int((lg.sing_u == 2).sum())
        rows.append(
            (
                f"{r.label}: det J_e crossings / σ changes / ticks at the algorithmic singularity",
                f"{crossings} / {flips} / {at}",
            )
        )
        rows.append(
            (
                f"{r.label}: ticks the tip moves against the stick, max joint speed",
                f"{int(np.sum(np.nan_to_num(against) > 90))}, {max_joint_speed(lg):.2f} rad/s",
            )
        )
    return Result(
        "The redundant arm: an algorithmic singularity crossed (SPEC §4.5)",
        "fig-redundant-algorithmic.png",
        rows,
        "With the latch the arm passes det J_e = 0 on the held sign: the tip reverses "
        "(the console shows the sign mismatch) and the joint speeds stay finite.  Without "
        "it σ is re-taken at every sign change and the arm chatters at the singularity.",
    )


def exp_redundant_damping(out: Path, progress: Progress) -> Result:
    track = track_from_segments(HELD_2MM)
    runs = [
        Run(f"{name}, base at 2 mm", name, track, [REDUNDANT, BENT_3, "sim.x_b0=0.002"])
        for name in ("redundant-free", "redundant-vs")
    ]
    for r in runs:
        progress(f"  {r.label}")
        _replay(r)
    _figure(
        runs, "u", "Damping by the self-motion, the tip held", out / "fig-redundant-damping.png"
    )
    free, vs = (r.log for r in runs)
    _, s_free = settle_time(free, 0.0, 8.0, lookback=0.0)
    _, s_vs = settle_time(vs, 0.0, 8.0, lookback=0.0)
    tip = np.hypot(vs.ee_u_x - vs.ee_u_x[0], vs.ee_u_y - vs.ee_u_y[0]).max()
    return Result(
        "The redundant arm: damping by the self-motion, the tip held (SPEC §4.5)",
        "fig-redundant-damping.png",
        [
            ("settle to 5 % from 2 mm, free (arms held)", f"{s_free:.2f} s"),
            ("settle to 5 % from 2 mm, redundant-vs (aim ≤ 0.8 s)", f"{s_vs:.3f} s"),
            ("faster than free decay (aim ≥ 10×)", f"{s_free / s_vs:.1f}×"),
            ("tip motion meanwhile (aim ≤ 0.5 mm)", f"{1e3 * tip:.3f} mm"),
            ("arm speed over the last second", f"{mean_joint_speed(vs, 7.0, 8.0, 'u'):.1e} rad/s"),
        ],
        "The self-motion n_J moves no tip, and its coupling momentum is det J_e per unit: "
        "scaled to the momentum law it damps the base as an extra arm would, while the "
        "tip stays where the operator left it.",
    )


def exp_redundant_dual(out: Path, progress: Progress) -> Result:
    track = track_from_segments(LOWER_DRIVEN)
    runs = [
        Run(
            "lower arm SC, 3-link arm holds its tip",
            "redundant-dual",
            track,
            [REDUNDANT, BENT_3, 'upper.vs="off"'],
        ),
        Run(
            "lower arm SC, 3-link arm damps (redundant-dual)",
            "redundant-dual",
            track,
            [REDUNDANT, BENT_3],
        ),
    ]
    for r in runs:
        progress(f"  {r.label}")
        _replay(r)
    _figure(
        runs,
        "ul",
        "The lower arm driven, the 3-link arm damping what it excites",
        out / "fig-redundant-dual.png",
    )
    t_rel = release_time(runs[0].log, LOWER_RELEASE_S - 0.5, "l")
    end = float(runs[0].log.t[runs[0].log.deadman == 1][-1])
    rows = []
    for r in runs:
        _, s = settle_time(r.log, t_rel, end)
        tip = np.hypot(r.log.ee_u_x - r.log.ee_u_x[0], r.log.ee_u_y - r.log.ee_u_y[0]).max()
        rows.append(
            (
                f"{r.label}: peak deflection, settle to 5 % after the release, upper tip moved",
                f"{1e3 * peak_deflection(r.log):.3f} mm, {s:.2f} s, {1e3 * tip:.2f} mm",
            )
        )
    return Result(
        "The redundant arm damps what the lower arm excites (redundant-dual)",
        "fig-redundant-dual.png",
        rows,
        "The operator drives the lower arm by SC with the right stick; the 3-link arm, its "
        "tip held, damps the base through its self-motion meanwhile.",
    )


REDUNDANT_EXPERIMENTS: list[tuple[str, Callable[[Path, Progress], Result]]] = [
    ("redundant arm: the locus by the tip", exp_redundant_locus),
    ("redundant arm: an algorithmic singularity", exp_redundant_algorithmic),
    ("redundant arm: damping by the self-motion", exp_redundant_damping),
    ("redundant arm: redundant-dual", exp_redundant_dual),
]
