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
    assert main(["robustness", "--truth", "testbed-like", "--truth-calibration", "x.toml"]) == 2
    assert "cannot read calibration file x.toml" in capsys.readouterr().err
    bad = tmp_path / "bad.toml"
    bad.write_text("[strain]\nvolts_per_metre = -1\n")
    assert main(["robustness", "--truth", "testbed-like", "--truth-calibration", str(bad)]) == 2
    assert "bad.toml" in capsys.readouterr().err
    json.dumps(FIGURES)


def test_a_truth_calibration_reaches_every_row_as_each_believes_it(monkeypatch, tmp_path):
    """`--truth-calibration`: the sim's box errs so in every row; the matched row
    believes the box's own calibration, the nominal the shipped one, the fitted row the
    fit's calibration.toml; the calibration run is made through that box too."""
    import server.tools.robustness as rb
    from server.plant.calibration import resolve_calibration
    from server.tools.replay import make_config

    box = resolve_calibration("testbed-like")
    seen: dict[str, dict] = {}

    def figures(belief, truth, phantom_s=20.0, sensing=None):
        row = "matched" if truth is None else "nominal" if belief == DEFAULT_MODEL else "fitted"
        seen[row] = sensing
        return dict.fromkeys(FIGURES, 1.0)

    def fitted_model(truth, out, seconds, progress, truth_calibration=None):
        seen["run"] = {"truth_calibration": truth_calibration}
        return tmp_path / "fit" / "model.xml", {}

    monkeypatch.setattr(rb, "figures", figures)
    monkeypatch.setattr(rb, "fitted_model", fitted_model)
    r = rb.robustness(DEFAULT_MODEL, lambda _m: None, truth_calibration=box)
    assert r["truth_calibration"] == str(box)
    assert seen["matched"] == {"truth_calibration": box, "calibration": box}
    assert seen["nominal"] == {"truth_calibration": box}
    assert seen["fitted"] == {"truth_calibration": box,
                              "calibration": tmp_path / "fit" / "calibration.toml"}  # fmt: skip
    assert seen["run"] == {"truth_calibration": box}
    (tmp_path / "fit").mkdir()
    (tmp_path / "fit" / "calibration.toml").write_text(box.read_text())
    cfg = make_config("sc", rb._sets(DEFAULT_MODEL, None, seen["fitted"]))
    assert cfg.sim.truth_calibration == box  # (what the sim plays: tests/plant/test_sim.py)
