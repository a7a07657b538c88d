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
]


def test_experiments_write_figures_and_a_report_with_measured_numbers(tmp_path, capsys):
    out = tmp_path / "exp"
    assert main(["experiments", "--out", str(out)]) == 0
    err = capsys.readouterr().err
    for i in range(1, 6):
        assert f"[{i}/5]" in err  # progress shown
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
