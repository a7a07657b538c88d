"""`trep experiments` end to end: figures, report, and the numbers in it."""

from __future__ import annotations

import re

from server.cli import main

FIGURES = [
    "fig5-single-reactionless.png",
    "fig6-7-dual-vs-symmetric.png",
    "fig8-sc-singularity.png",
    "fig-sc-dls-jinv.png",
    "fig9-vibration-suppression.png",
    # --model redundant adds the 3-link arm's (SPEC §4.5)
    "fig-redundant-locus.png",
    "fig-redundant-algorithmic.png",
    "fig-redundant-damping.png",
    "fig-redundant-dual.png",
]


def _num(report: str, pattern: str) -> list[float]:
    return [float(v) for v in re.findall(pattern, report)]


def test_experiments_write_figures_and_a_report_with_measured_numbers(tmp_path, capsys):
    out = tmp_path / "exp"
    assert main(["experiments", "--out", str(out), "--model", "redundant"]) == 0
    err = capsys.readouterr().err
    for i in range(1, 10):
        assert f"[{i}/9]" in err  # progress shown
    for name in FIGURES:
        data = (out / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000
    report = (out / "report.md").read_text()
    for name in FIGURES:
        assert f"]({name})" in report
    ratio = float(re.search(r"ratio \(target ≤ 5 %\) \| ([\d.]+) %", report).group(1))
    assert ratio <= 5.0
    settles = [
        float(s)
        for s in re.findall(
            r"vs-(?:upper|lower) \(target ≤ 0.6 s\) \| "
            r"([\d.]+) s",
            report,
        )
    ]
    assert len(settles) == 2 and max(settles) <= 0.6
    asym = float(re.search(r"symmetric \(asymmetric start\) \| ([\d.]+) %", report).group(1))
    assert asym > 25
    # the redundant arm, with the 25 Hz servos and the gauge noise as they are
    assert _num(report, r"redundant ratio \(aim ≤ 5 %\) \| ([\d.]+) %")[0] <= 5.0
    on, off = _num(report, r"latch o(?:n|ff): det J_e crossings / σ changes / ticks at the "
                           r"algorithmic singularity \| (\d+) / \d+ / \d+")  # fmt: skip
    assert on == 1 and off > 3  # held through once; re-taken, it chatters
    assert _num(report, r"latch on: ticks the tip moves against the stick, max joint "
                        r"speed \| (\d+)")[0] > 500  # the tip reversed  # fmt: skip
    assert _num(report, r"redundant-vs \(aim ≤ 0.8 s\) \| ([\d.]+) s")[0] <= 0.8
    assert _num(report, r"free decay \(aim ≥ 10×\) \| ([\d.]+)×")[0] >= 10.0
    assert _num(report, r"tip motion meanwhile \(aim ≤ 0.5 mm\) \| ([\d.]+) mm")[0] <= 0.5
    held, damped = _num(report, r"after the release, upper tip moved \| [\d.]+ mm, ([\d.]+) s")
    assert damped < 0.5 * held


def test_experiments_refuse_an_unknown_model(tmp_path, capsys):
    assert main(["experiments", "--out", str(tmp_path / "x"), "--model", "other"]) == 2
    assert "the experiments know 'trep' and 'redundant'" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
