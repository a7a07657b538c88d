"""`trep robustness` (SPEC §14): the console's figures when the robot is not the
model — for the matched model, the nominal model on a truth, and the model fitted from
one calibration run on that truth — in one table: what a lab reads first.  "Matched"
is the controllers believing the truth itself: what this robot allows at best."""

from __future__ import annotations

import logging
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from server.inputfile import InputTrack, SessionEvent, read_input_csv
from server.plant.sim import DEFAULT_MODEL, load_model
from server.tools.analysis import (
    Log,
    direction_error_deg,
    peak_deflection,
    release_time,
    settle_time,
)
from server.tools.inputs import LOCUS_RELEASE_S, SINGULARITY, track_from_segments
from server.tools.replay import make_config, run_replay

log = logging.getLogger(__name__)

PAPER_INPUT = Path(__file__).with_name("data") / "paper-input.csv"
HOME = np.array([np.pi / 2, 0.0, np.pi / 2, 0.0])
FIGURES = {  # key: (what, unit, better)
    "reactionless_peak_pct": ("reactionless peak base deflection vs SC", "%", "lower"),
    "vs_settle_ratio": ("vibration suppression: settle, none / vs-upper", "x", "higher"),
    "sc_dir_p99_deg": ("SC tip direction error p99, through the singularity", "deg", "lower"),
    "homing_residual_mrad": ("homing: largest joint error once home", "mrad", "lower"),
    "phantom_tip_p95_mm": ("phantom tip error p95 at 6 s round trip (sc)", "mm", "lower"),
    "phantom_band_coverage": ("phantom band coverage at 6 s", "", "higher"),
}
Progress = Callable[[str], None]


def _sets(belief: Path, truth: Path | None, sensing: dict[str, Path]) -> list[str]:
    """`sensing`: the sim's truth_calibration and the calibration believed, if any."""
    return [
        f"sim.model_path={belief}",
        *([f"sim.plant_model={truth}"] if truth else []),
        *(f"sim.{k}={v}" for k, v in sensing.items()),
    ]


def _replay(track: InputTrack, preset: str, sets: list[str]) -> Log:
    cfg = make_config(preset, sets)
    return Log(run_replay(track, cfg), links_u=cfg.links_u)


def _homing_track() -> InputTrack:
    """2 s driving out of home, let go, then a reset: the travel home, 6 s to settle."""
    t = np.arange(0.0, 10.0, 0.01)
    axes = np.zeros((len(t), 4))
    buttons = np.zeros((len(t), 17))
    drive = (t >= 0.5) & (t < 2.5)
    axes[drive, 0] = axes[drive, 1] = 0.5
    buttons[(t >= 0.3) & (t < 2.5), 4] = 1.0  # taken with the stick centred
    return InputTrack(t=t, axes=axes, buttons=buttons, events=(SessionEvent(3000, reset=True),))


def figures(
    belief: Path,
    truth: Path | None,
    phantom_s: float = 20.0,
    sensing: dict[str, Path] | None = None,
) -> dict[str, Any]:
    """The figures with the controllers on `belief` and the plant on `truth` (its
    sensors and drives erring as `sensing` says: SimConfig's truth_calibration against
    the calibration believed)."""
    from server.tools.phantom_errors import phantom_errors

    sensing = sensing or {}
    sets = _sets(belief, truth, sensing)
    paper = read_input_csv(PAPER_INPUT)
    sc, rl = _replay(paper, "sc", sets), _replay(paper, "reactionless-single", sets)
    vs = _replay(paper, "vs-upper", sets)
    t_rel = release_time(sc, LOCUS_RELEASE_S)
    end = float(sc.t[sc.deadman == 1][-1])
    _, s_sc = settle_time(sc, t_rel, end)
    _, s_vs = settle_time(vs, t_rel, end)
    sing = _replay(track_from_segments(SINGULARITY), "sc", sets)
    err = direction_error_deg(sing, sc_sign=True)
    home = _replay(_homing_track(), "sc", sets)
    q_end = np.array([home[f"q_{j}"][-1] for j in ("u1", "u2", "l1", "l2")])
    onboard = load_model(truth) if truth else None
    ph = phantom_errors(
        "trep", "sc", 6.0, phantom_s, onboard=onboard, belief=belief, sensing=dict(sensing)
    )
    return {
        "reactionless_peak_pct": 100
        * peak_deflection(rl, 0, LOCUS_RELEASE_S)
        / peak_deflection(sc, 0, LOCUS_RELEASE_S),
        "vs_settle_ratio": s_sc / s_vs if s_vs > 0 else float("inf"),
        "sc_dir_p99_deg": float(np.percentile(err, 99)),
        "homing_residual_mrad": float(1e3 * np.max(np.abs(q_end - HOME))),
        "phantom_tip_p95_mm": ph["tip_err_p95_mm"],
        "phantom_band_coverage": ph["band_coverage"],
    }


def fitted_model(
    truth: Path,
    out: Path,
    seconds: float,
    progress: Progress,
    truth_calibration: Path | None = None,
) -> tuple[Path, dict]:
    """One calibration run on the truth (sim; its box calibrated as `truth_calibration`
    says, the shipped calibration believed), identified: the fitted model file (its
    calibration.toml beside it)."""
    from server.identify.data import load
    from server.identify.excitation import PRESET, SETTINGS, excitation
    from server.identify.fit import identify
    from server.identify.params import DEFAULT_FIT
    from server.identify.write import write_all
    from server.plant.calibration import load_calibration
    from server.recording.as_csv import write_state_csv

    track = excitation(seconds)
    sensing = {"truth_calibration": truth_calibration} if truth_calibration else {}
    rows = run_replay(
        track, make_config(PRESET, [*SETTINGS, *_sets(DEFAULT_MODEL, truth, sensing)])
    )
    run = out / "calibration-run.csv"
    write_state_csv(run, rows)
    progress(f"robustness: a {seconds:.0f} s calibration run on {truth.name}, identified…")
    cal = load_calibration()
    fit = identify([load(run)], DEFAULT_MODEL, cal, DEFAULT_FIT, progress)
    write_all(out / "fit", fit, DEFAULT_MODEL, cal)
    return out / "fit" / "model.xml", fit.as_json()


def robustness(
    truth: Path,
    progress: Progress,
    calibration_s: float = 90.0,
    phantom_s: float = 20.0,
    keep: Path | None = None,
    truth_calibration: Path | None = None,
) -> dict[str, Any]:
    """{"rows": {"matched", "nominal", "fitted"} -> figures, "fit": the identification}.
    `truth_calibration`: the robot's I/O box as it really is (the sim's sensors and
    drives err so against the calibration believed: the shipped one, or the fitted)."""
    tc = truth_calibration
    own = {"truth_calibration": tc, "calibration": tc} if tc else {}
    with tempfile.TemporaryDirectory(prefix="trep-robust-") as tmp:
        out = keep or Path(tmp)
        # matched: the controllers know the truth itself (the best this robot allows)
        progress("robustness: the matched model (the controllers believe the truth)…")
        matched = figures(truth, None, phantom_s, own)
        progress(f"robustness: the nominal model on {truth.name}…")
        nominal = figures(DEFAULT_MODEL, truth, phantom_s, {"truth_calibration": tc} if tc else {})
        model, fit = fitted_model(truth, out, calibration_s, progress, tc)
        progress("robustness: the fitted model on the truth…")
        fitted_cal = {"truth_calibration": tc, "calibration": model.with_name("calibration.toml")}
        fitted = figures(model, truth, phantom_s, fitted_cal if tc else {})
    return {
        "truth": str(truth),
        "truth_calibration": str(tc) if tc else None,
        "rows": {"matched": matched, "nominal": nominal, "fitted": fitted},
        "fit": fit,
    }


def table(r: dict[str, Any]) -> str:
    rows = r["rows"]
    lines = [
        f"Figures under mismatch: truth {r['truth']}",
        "",
        "| figure | matched | nominal on truth | fitted on truth | fitted vs matched |",
        "|---|---|---|---|---|",
    ]
    for key, (what, unit, _better) in FIGURES.items():
        vals = [rows[c][key] for c in ("matched", "nominal", "fitted")]
        cells = ["—" if v is None else f"{v:.4g} {unit}".strip() for v in vals]
        m, f = vals[0], vals[2]
        rel = "—" if m in (None, 0) or f is None else f"{100 * (f - m) / abs(m):+.1f} %"
        lines.append(f"| {what} | {' | '.join(cells)} | {rel} |")
    return "\n".join(lines)
