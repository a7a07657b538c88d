"""The base observer against the true state, and against a raw difference."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from server.inputfile import read_input_csv
from server.tools.analysis import Log
from server.tools.inputs import LOCUS_RELEASE_S
from server.tools.replay import make_config, run_replay
from tests.conftest import report

PAPER_INPUT = Path(__file__).resolve().parents[2] / "server" / "tools" / "data" / "paper-input.csv"


def test_observer_tracks_the_base_far_better_than_differencing_the_gauge():
    log = Log(run_replay(read_input_csv(PAPER_INPUT), make_config("sc")))
    sel = log.t > 0.2
    x_err = np.sqrt(np.mean((log.xb_est - log.x_b)[sel] ** 2))
    v_err = np.sqrt(np.mean((log.dxb_est - log.dx_b)[sel] ** 2))
    raw = np.gradient(log.defl_meas, log.t)
    raw_err = np.sqrt(np.mean((raw - log.dx_b)[sel] ** 2))
    v_rms = np.sqrt(np.mean(log.dx_b[sel] ** 2))
    gauge_err = np.sqrt(np.mean((log.defl_meas - log.x_b)[sel] ** 2))
    report(
        "observer",
        {
            "x_rms_error_m": x_err,
            "gauge_rms_error_m": gauge_err,
            "v_rms_error": v_err,
            "raw_difference_v_rms_error": raw_err,
            "v_rms": v_rms,
        },
    )
    assert LOCUS_RELEASE_S < log.t[-1]
    assert v_err < 0.25 * v_rms  # a usable velocity estimate
    assert v_err < raw_err / 5  # and far better than differencing
    assert x_err < gauge_err  # even the position is cleaner than the gauge itself
