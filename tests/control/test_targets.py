"""Issue-3 targets on the shipped stick input, sim defaults (noise, servo lag) on.

Each figure is measured from replay logs with server/tools/analysis.py, the same code
`trep experiments` reports with, and written to test-artifacts/targets.json.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from server.inputfile import read_input_csv
from server.tools.analysis import (
    Log,
    joint_travel,
    mean_joint_speed,
    peak_deflection,
    release_time,
    settle_time,
)
from server.tools.inputs import LOCUS_RELEASE_S
from server.tools.replay import make_config, run_replay
from tests.conftest import replay, report

PAPER_INPUT = Path(__file__).resolve().parents[2] / "server" / "tools" / "data" / "paper-input.csv"
FIGURES: dict[str, dict[str, float]] = {}


@pytest.fixture(scope="module")
def logs() -> dict[str, Log]:
    track = read_input_csv(PAPER_INPUT)
    names = ["sc", "reactionless-single", "reactionless-dual", "symmetric", "vs-upper", "vs-lower"]
    return {n: Log(run_replay(track, make_config(n))) for n in names}


@pytest.fixture(scope="module", autouse=True)
def _write_figures():
    yield
    report("targets", FIGURES)


def _held_until(log: Log) -> float:
    """The deadman drops at the end of the input: settle windows stop before that."""
    return float(log.t[log.deadman == 1][-1])


@pytest.mark.parametrize("name", ["reactionless-single", "reactionless-dual", "symmetric"])
def test_reactionless_and_symmetric_keep_the_base_quiet(logs, name):
    sc, log = logs["sc"], logs[name]
    ratio = peak_deflection(log, 0, LOCUS_RELEASE_S) / peak_deflection(sc, 0, LOCUS_RELEASE_S)
    FIGURES[name] = {
        "peak_ratio_vs_sc": ratio,
        "upper_travel_rad": joint_travel(log, "u"),
        "peak_mm": 1e3 * peak_deflection(log, 0, LOCUS_RELEASE_S),
    }
    assert ratio <= 0.05
    assert joint_travel(log, "u") > 2.0  # the upper arm really moves
    assert joint_travel(sc, "u") > 2.0


@pytest.mark.parametrize(("name", "arm"), [("vs-upper", "u"), ("vs-lower", "l")])
def test_vibration_suppression_settles_ten_times_faster_and_the_arm_ends_at_rest(logs, name, arm):
    sc, log = logs["sc"], logs[name]
    t_rel = release_time(log, LOCUS_RELEASE_S)
    assert release_time(sc, LOCUS_RELEASE_S) == t_rel  # same input, same release
    end = _held_until(log)
    amp, settle = settle_time(log, t_rel, end)
    _amp_sc, settle_sc = settle_time(sc, t_rel, end)
    rest = mean_joint_speed(log, end - 1.0, end, arm)
    FIGURES[name] = {
        "amplitude_mm": 1e3 * amp,
        "settle_s": settle,
        "sc_settle_s": settle_sc,
        "speedup": settle_sc / settle,
        "suppressor_mean_speed_last_s": rest,
    }
    assert settle <= 0.6
    assert settle_sc >= 10 * settle
    assert rest < 0.01
    assert amp > 50e-6  # there was a vibration to suppress


HOLD = [(4.0, (0.0, 0.0, 0.0, 0.0), True), (0.2, (0.0, 0.0, 0.0, 0.0), False)]
DEFLECTED = "sim.x_b0=0.0002"  # suppression engages on an already deflected base


def test_paper_law_settles_the_base_but_leaves_the_arm_drifting_momentum_law_does_not():
    out = {}
    for law in ("momentum", "paper"):
        log = replay(HOLD, "vs-upper", [DEFLECTED, f'vs.law="{law}"'])
        _amp, settle = settle_time(log, 0.0, 4.0, lookback=0.0)
        early = mean_joint_speed(log, 2.0, 3.0, "u")
        late = mean_joint_speed(log, 3.0, 4.0, "u")
        out[law] = {"settle_s": settle, "arm_speed_2_3s": early, "arm_speed_3_4s": late}
    FIGURES["paper-vs-momentum"] = out
    assert out["momentum"]["settle_s"] <= 0.6 and out["paper"]["settle_s"] <= 0.6
    assert out["momentum"]["arm_speed_3_4s"] < 0.01
    # the paper law's arm keeps going at an almost constant speed
    assert out["paper"]["arm_speed_3_4s"] > 0.05
    assert out["paper"]["arm_speed_3_4s"] == pytest.approx(out["paper"]["arm_speed_2_3s"], rel=0.2)


LOCUS_SHORT = [
    (0.3, (0.0, 0.0, 0.0, 0.0), True),
    (1.2, (0.0, 0.8, 0.0, 0.0), True),
    (1.0, (0.7, 0.0, 0.0, 0.0), True),
    (1.0, (0.0, -0.6, 0.0, 0.0), True),
    (1.0, (-0.7, 0.3, 0.0, 0.0), True),
    (0.5, (0.0, 0.0, 0.0, 0.0), False),
]
ASYMMETRIC = "sim.q0=[1.5707963267948966, 0.0, 1.9, -0.9]"


def test_symmetric_fails_from_an_asymmetric_start_reactionless_dual_still_cancels():
    sc = peak_deflection(replay(LOCUS_SHORT, "sc", [ASYMMETRIC]))
    sym = peak_deflection(replay(LOCUS_SHORT, "symmetric", [ASYMMETRIC])) / sc
    dual = peak_deflection(replay(LOCUS_SHORT, "reactionless-dual", [ASYMMETRIC])) / sc
    FIGURES["asymmetric-start"] = {"symmetric_peak_ratio": sym, "dual_peak_ratio": dual}
    assert sym > 0.25
    assert dual <= 0.05


def test_single_arm_reactionless_passes_the_stretched_singularity_smoothly():
    from server.tools.inputs import SINGULARITY

    sc = replay(SINGULARITY, "sc")
    log = replay(SINGULARITY, "reactionless-single")
    commanded = (log.cmd_u_x != 0) | (log.cmd_u_y != 0)
    crossings = [
        k for k in range(1, len(log)) if commanded[k] and log.q_u2[k] * log.q_u2[k - 1] < 0
    ]
    assert crossings, "the arm never reached the other side of θ2 = 0"
    for k in crossings:  # the command is continuous across the singularity
        window = slice(k - 20, k + 20)
        for j in ("u1", "u2"):
            steps = abs(log[f"dq_cmd_{j}"][window][1:] - log[f"dq_cmd_{j}"][window][:-1])
            assert steps.max() < 0.01
    ratio = peak_deflection(log) / peak_deflection(sc)
    FIGURES["reactionless-single-singularity"] = {
        "crossings": len(crossings),
        "peak_ratio_vs_sc": ratio,
    }
    assert ratio <= 0.05


def test_suppression_composed_with_teleoperation_keeps_the_base_quiet_while_driving(logs):
    """vs "always": suppression in the range of H_bmᵀ, the operator in its null space."""
    track = read_input_csv(PAPER_INPUT)
    log = Log(run_replay(track, make_config("sc", ['upper.vs="always"'])))
    sc = logs["sc"]
    ratio = peak_deflection(log, 0, LOCUS_RELEASE_S) / peak_deflection(sc, 0, LOCUS_RELEASE_S)
    FIGURES["vs-always"] = {"peak_ratio_vs_sc": ratio, "upper_travel_rad": joint_travel(log)}
    assert ratio <= 0.05
    assert joint_travel(log, "u") > 2.0
    assert log.vs_u[log.deadman == 1].all()
