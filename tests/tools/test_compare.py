"""`trep compare` (SPEC §8.1): presets in parallel, a summary, a report, plots; each
preset's figures and log exactly those of its own `trep replay`."""

from __future__ import annotations

import json
from pathlib import Path

import polars as pl
import pytest

from server.cli import main
from server.control.modes import PRESETS_2, PRESETS_3
from server.inputfile import write_input_csv
from server.tools.analysis import Log, summary
from server.tools.inputs import long_track

KEYS = ("preset", "base_peak_m", "base_rms_m", "settle_s", "tip_dir_err_p99_deg", "dq_max",
        "stall_ticks", "mismatch_ticks", "tip_path_m", "followed", "wall_s")  # fmt: skip


@pytest.fixture(scope="module")
def short_input(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("input") / "short.csv"
    write_input_csv(path, long_track(0.08, seed=3))  # 4.8 s of stick, deadman and releases
    return path


@pytest.fixture(scope="module")
def compared(short_input, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("cmp") / "all"
    assert main(["compare", str(short_input), "--presets", "all", "--out", str(out), "-q"]) == 0
    return out


def test_every_preset_is_summarised_in_order_with_the_spec_figures(compared):
    rows = json.loads((compared / "summary.json").read_text())
    assert [r["preset"] for r in rows] == list(PRESETS_2)
    for r in rows:
        assert set(KEYS) <= set(r), r
        assert r["wall_s"] > 0 and r["base_peak_m"] >= r["base_rms_m"] >= 0
    by = {r["preset"]: r for r in rows}
    # The physics shows through: reactionless motion keeps the base far quieter than SC.
    assert by["reactionless-dual"]["base_peak_m"] < 0.2 * by["sc"]["base_peak_m"]
    assert by["jinv"]["stall_ticks"] > 0  # stuck at the singular home posture
    # ... so its quiet base means nothing: it did not follow the stick, and says so
    assert by["jinv"]["followed"] is False and by["jinv"]["tip_path_m"] < 1e-6
    assert all(r["followed"] for r in rows if r["preset"] != "jinv")
    assert "Did not follow the stick: jinv." in (compared / "report.md").read_text()
    assert "Did not follow the stick: jinv." in (compared / "report.html").read_text()
    assert str(compared) not in (compared / "report.md").read_text()  # no absolute paths


def test_the_report_and_the_plots_are_written(compared):
    report = (compared / "report.md").read_text()
    for name in PRESETS_2:
        assert f"| `{name}` |" in report
    for png in ("base_deflection.png", "tip_paths.png"):
        data = (compared / png).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
        assert f"]({png})" in report


def test_each_preset_equals_its_own_replay_exactly(compared, short_input, tmp_path):
    rows = {r["preset"]: r for r in json.loads((compared / "summary.json").read_text())}
    for preset in ("dls", "vs-upper"):
        out = tmp_path / f"{preset}.csv"
        assert main(["replay", str(short_input), "--preset", preset, "--out", str(out), "-q"]) == 0
        assert out.read_bytes() == (compared / f"{preset}.csv").read_bytes()
        figures = summary(Log(pl.read_csv(out).to_numpy()), sc_sign=preset != "dls")
        # (`followed` is against the other presets of the run: not a replay's own)
        assert {k: v for k, v in rows[preset].items() if k not in ("wall_s", "followed")} == {
            "preset": preset,
            **figures,
        }


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--presets", "sc,warp"], "unknown preset(s) warp; known presets: sc, sc-nolatch"),
        (["--presets", "sc,sc"], "named twice"),
        (["--presets", "sc", "--jobs", "0"], "--jobs must be at least 1"),
        (["--presets", "sc", "--set", "sc.b0=-1"], "sc.b0"),
        (["--presets", "sc", "--model", "nonesuch"], "neither a shipped model"),
    ],
)
def test_bad_options_exit_2_naming_the_problem(args, message, short_input, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["compare", str(short_input), "--out", str(out), *args]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists() or not any(out.iterdir())


def test_a_non_empty_out_folder_is_refused_unless_forced(short_input, tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    args = ["compare", str(short_input), "--presets", "sc", "--out", str(out), "-q"]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "not empty" in err and "--force" in err
    assert sorted(p.name for p in out.iterdir()) == ["keep.txt"]
    assert main([*args, "--force"]) == 0
    assert (out / "summary.json").exists() and (out / "keep.txt").read_text() == "mine"


def test_the_redundant_model_compares_its_own_presets(short_input, tmp_path, capsys):
    out = tmp_path / "r"
    assert main(["compare", str(short_input), "--presets", "all", "--model", "redundant",
                 "--out", str(out), "-q"]) == 0  # fmt: skip
    rows = {r["preset"]: r for r in json.loads((out / "summary.json").read_text())}
    assert list(rows) == list(PRESETS_3)
    # one arm, tip and no reaction: far quieter than the tip-only pseudo-inverse
    assert (
        rows["redundant-reactionless"]["base_peak_m"] < 0.2 * rows["redundant-free"]["base_peak_m"]
    )
    header = (out / "redundant-vs.csv").read_text().partition("\n")[0]
    assert header.endswith("q_u3,dq_u3,dq_cmd_u3,det_je_u,sing_u")
    capsys.readouterr()
    assert main(["compare", str(short_input), "--presets", "sc", "--model", "redundant",
                 "--out", str(tmp_path / "x"), "-q"]) == 2  # fmt: skip
    assert "is for a 2-link upper arm" in capsys.readouterr().err
