"""The §8.1 figures accumulated piece by piece (SPEC §9.1): the same bits however the
replay is cut, equal to the whole-log computation on the shipped inputs, and to a hand
computation on a small log."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from server.control.modes import presets_for
from server.inputfile import read_input_csv
from server.merit import followed
from server.plant.sim import resolve_model
from server.signals import ROW_COLUMNS
from server.tools import analysis as an
from server.tools.figures import Figures
from server.tools.replay import SC_METHODS, figures_replay, make_config, run_replay

DATA = Path(__file__).resolve().parents[2] / "server" / "tools" / "data"
COL = {c: i for i, c in enumerate(ROW_COLUMNS)}


def _last_release(log: an.Log) -> float | None:
    """The last tick at which the operator's tip command (either arm) went back to
    zero after moving, or None if it never moved (the whole log's own computation)."""
    moving = (np.hypot(log.cmd_u_x, log.cmd_u_y) + np.hypot(log.cmd_l_x, log.cmd_l_y)) > 0
    ends = np.flatnonzero(moving[:-1] & ~moving[1:])
    return float(log.t[ends[-1] + 1]) if len(ends) else None


def _whole_log(log: an.Log, sc: bool) -> dict:
    """The figures as numpy computes them over the whole log at once (the reference)."""
    x = log.x_b
    release = _last_release(log)
    amp, settle = an.settle_time(log, release, floor=1e-6)
    settled = amp == 0.0 or settle < float(log.t[-1]) - release - 1e-9
    err = an.direction_error_deg(log, sc)
    return {
        "base_peak_m": float(np.max(np.abs(x))),
        "base_rms_m": float(np.sqrt(np.mean(x * x))),
        "settle_s": settle if settled else None,
        "last_release_s": release,
        "tip_dir_err_p99_deg": float(np.percentile(err, 99)) if len(err) else None,
        "dq_max": an.max_joint_speed(log, commanded=False),
        "stall_ticks": int(np.count_nonzero((log.stall_u != 0) | (log.stall_l != 0))),
        "mismatch_ticks": int(np.count_nonzero((log.mismatch_u != 0) | (log.mismatch_l != 0))),
    }


CASES = [(m, n, p) for m, links in (("trep", 2), ("redundant", 3)) for n in ("demo", "paper")
         for p in presets_for(links)]  # fmt: skip


@pytest.mark.parametrize(("model", "name", "preset"), CASES)
def test_streamed_figures_equal_the_whole_log_and_do_not_depend_on_the_pieces(model, name, preset):
    track = read_input_csv(DATA / f"{name}-input.csv")
    cfg = make_config(preset, [f"sim.model_path={resolve_model(model)}"])
    data = run_replay(track, cfg, events=False)
    sc = cfg.upper.ik in SC_METHODS
    cut = []
    for size in (13, 777, len(data)):  # small and odd pieces, the whole log
        f = Figures(cfg.links_u, sc)
        for k in range(0, len(data), size):
            f.add(data[k : k + size])
        cut.append(f.finish())
    assert cut[0] == cut[1] == cut[2]  # every bit, however the replay was cut
    assert figures_replay(track, cfg) == cut[0]  # and as a replay streams it
    got, ref = cut[0], _whole_log(an.Log(data, links_u=cfg.links_u), sc)
    for key in ("base_peak_m", "settle_s", "last_release_s", "dq_max", "stall_ticks",
                "mismatch_ticks"):  # fmt: skip
        assert got[key] == ref[key], key  # to the last bit
    # A sum in blocks vs numpy's pairwise sum over the whole log: the last bit may differ.
    assert got["base_rms_m"] == pytest.approx(ref["base_rms_m"], rel=1e-15, abs=1e-30)
    # arccos near 0° turns a 1-ulp difference in a cosine into ~1e-10 of the angle
    if ref["tip_dir_err_p99_deg"] is None:
        assert got["tip_dir_err_p99_deg"] is None
    else:
        assert got["tip_dir_err_p99_deg"] == pytest.approx(ref["tip_dir_err_p99_deg"], rel=1e-9)


def _rows(n: int) -> np.ndarray:
    rows = np.zeros((n, len(ROW_COLUMNS)))
    rows[:, COL["t"]] = np.arange(n) * 0.1
    return rows


def test_the_figures_of_a_small_log_by_hand():
    """20 ticks of 0.1 s: the stick pushed for ticks 2..5 (released at tick 6, t = 0.6),
    the base swinging to 4 mm and decaying, the upper tip along a 3-4-5 triangle."""
    r = _rows(20)
    r[2:6, COL["cmd_u_x"]] = 0.01
    x = [0, 0, 1, 2, 4, -3, 2, -1, 0.5, -0.3, 0.15, 0.1, 0.05, 0, 0, 0, 0, 0, 0, 0.0]
    r[:, COL["x_b"]] = np.array(x) * 1e-3
    r[1:, COL["ee_u_x"]] = 0.03  # a 3 cm step at tick 1,
    r[2:, COL["ee_u_y"]] = 0.04  # then 4 cm up at tick 2: 7 cm of path
    r[3, COL["stall_u"]] = r[4, COL["stall_l"]] = 1
    r[4, COL["mismatch_u"]] = 1
    r[7, COL["dq_l2"]] = -0.75
    f = Figures(2, sc_sign=False)
    f.add(r[:7])
    f.add(r[7:])
    got = f.finish()
    assert got["base_peak_m"] == 4e-3
    assert got["base_rms_m"] == pytest.approx(np.sqrt(np.mean((np.array(x) * 1e-3) ** 2)))
    assert got["last_release_s"] == pytest.approx(0.6)
    # The vibration at release: peak |x_b| in [0.0, 0.9) = 4 mm; 5 % of it is 0.2 mm, last
    # exceeded at tick 9 (0.3 mm), 0.3 s after the release.
    assert got["settle_s"] == pytest.approx(0.3) and got["settled"] is True
    assert got["tip_path_m"] == pytest.approx(0.07)
    assert got["stall_ticks"] == 2 and got["mismatch_ticks"] == 1
    assert got["dq_max"] == 0.75
    assert got["tip_dir_err_p99_deg"] is None  # the arm never moved under a command


def test_a_log_that_ends_still_swinging_has_not_settled():
    r = _rows(12)
    r[1:3, COL["cmd_u_y"]] = 0.01
    r[:, COL["x_b"]] = 1e-3 * (-1.0) ** np.arange(12)  # ±1 mm to the end: no decay
    got = Figures(2, sc_sign=False)
    got.add(r)
    out = got.finish()
    assert out["last_release_s"] == pytest.approx(0.3)
    assert out["settle_s"] is None and out["settled"] is False


def test_a_method_that_stalled_did_not_follow():
    assert followed([0.30, 0.02, 0.031, 0.0]) == [True, False, True, False]
    assert followed([0.0, 0.0]) == [False, False]  # nobody moved: nobody followed
