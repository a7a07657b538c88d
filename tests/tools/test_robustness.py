"""`trep robustness` (SPEC §14) on a small truth: the beam stiffer and the upper payload
heavier than believed.  The nominal model's phantom is off by tenths of a millimetre, the fitted
model's an order smaller; the controllers' figures with the fitted model are the matched ones'."""

from __future__ import annotations

import json

import mujoco
import pytest

from server.cli import main
from server.plant.sim import DEFAULT_MODEL
from server.tools.robustness import FIGURES, robustness, table


@pytest.fixture(scope="module")
def result(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("truth")
    spec = mujoco.MjSpec.from_file(str(DEFAULT_MODEL))
    spec.joint("x_b").stiffness[0] = 330.0
    spec.body("u_tip_payload").mass = 0.12
    truth = tmp / "truth.xml"
    truth.write_text(spec.to_xml())
    return robustness(truth, lambda _m: None, calibration_s=30.0, phantom_s=8.0)


def test_the_fitted_model_recovers_the_figures_the_nominal_one_loses(result):
    rows = result["rows"]
    assert set(rows) == {"matched", "nominal", "fitted"}
    m, n, f = rows["matched"], rows["nominal"], rows["fitted"]
    # the phantom: a stiffer beam and a heavier tip make the nominal twin wrong
    assert n["phantom_tip_p95_mm"] > 0.05 and n["phantom_tip_p95_mm"] > 5 * f["phantom_tip_p95_mm"]
    assert f["phantom_tip_p95_mm"] <= 1.0
    for key in ("reactionless_peak_pct", "vs_settle_ratio"):
        assert abs(f[key] - m[key]) <= 0.10 * abs(m[key]) + 0.05, (key, m[key], f[key])
    assert result["fit"]["base.stiffness"]["value"] == pytest.approx(330.0, rel=0.02)


def test_the_table_names_every_figure_and_each_model(result):
    text = table(result)
    for what, _unit, _better in FIGURES.values():
        assert what in text
    assert "| matched | nominal on truth | fitted on truth |" in text


def test_bad_truths_are_named(capsys, tmp_path):
    assert main(["robustness", "--truth", "nowhere.xml"]) == 2
    assert "--truth nowhere.xml: neither a shipped model" in capsys.readouterr().err
    assert main(["robustness", "--truth", "redundant"]) == 2
    assert "is not the robot of" in capsys.readouterr().err
    assert main(["robustness", "--truth", "testbed-like", "--truth-calibration", "x"]) == 2
    assert "no I/O box" in capsys.readouterr().err
    json.dumps(FIGURES)
