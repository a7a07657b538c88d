"""`trep replay` end to end (SPEC §8.1–§8.3), including every bad-input case."""

from __future__ import annotations

import csv
import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from server.cli import main
from server.control.modes import PRESETS, PRESETS_3
from server.inputfile import write_input_csv
from server.signals import INPUT_COLUMNS, STATE_COLUMNS, log_columns
from server.tools.inputs import track_from_segments

Z = (0.0, 0.0, 0.0, 0.0)
SHORT = [(0.1, Z, False), (0.4, (0.0, 0.8, 0.0, 0.0), True), (0.2, Z, False)]


@pytest.fixture
def good_input(tmp_path: Path) -> Path:
    path = tmp_path / "input.csv"
    write_input_csv(path, track_from_segments(SHORT))
    return path


def _rows(path: Path) -> list[list[str]]:
    with path.open(newline="") as fh:
        return list(csv.reader(fh))


def test_replay_writes_one_row_per_tick_with_every_column(good_input, tmp_path):
    out = tmp_path / "out.csv"
    assert main(["replay", str(good_input), "--preset", "sc", "--out", str(out), "-q"]) == 0
    rows = _rows(out)
    header = rows[0]
    assert tuple(header[: len(STATE_COLUMNS)]) == STATE_COLUMNS
    data = np.array(rows[1:], dtype=float)
    duration = float(_rows(good_input)[-1][0])
    assert len(data) == math.floor(duration / 0.001 + 1e-9) + 1
    np.testing.assert_allclose(np.diff(data[:, 0]), 0.001, atol=1e-12)
    # both arms start at home
    np.testing.assert_allclose(data[0, 4:8], [math.pi / 2, 0.0, math.pi / 2, 0.0])
    col = {n: i for i, n in enumerate(header)}
    assert np.max(np.abs(data[:, col["dq_u2"]])) > 0.1  # the arm moved
    assert set(np.unique(data[:, col["deadman"]])) == {0.0, 1.0}


def test_replay_is_reproducible_with_the_same_seed(good_input, tmp_path):
    a, b, c = tmp_path / "a.csv", tmp_path / "b.csv", tmp_path / "c.csv"
    main(["replay", str(good_input), "--preset", "sc", "--out", str(a), "-q"])
    main(["replay", str(good_input), "--preset", "sc", "--out", str(b), "-q"])
    main(
        ["replay", str(good_input), "--preset", "sc", "--out", str(c), "-q", "--set", "sim.seed=5"]
    )
    assert a.read_bytes() == b.read_bytes()
    assert a.read_bytes() != c.read_bytes()  # the sensor noise differs


def test_installed_console_script_runs(good_input, tmp_path):
    trep = shutil.which("trep") or str(Path(sys.executable).with_name("trep"))
    out = tmp_path / "out.csv"
    proc = subprocess.run(
        [trep, "replay", str(good_input), "--preset", "dls", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    assert "100%" in proc.stderr  # progress shown
    assert "real time" in proc.stderr
    assert out.is_file()


@pytest.mark.parametrize("preset", list(PRESETS))
def test_every_preset_runs(preset, good_input, tmp_path):
    out = tmp_path / "o.csv"
    model = ["--model", "redundant"] if preset in PRESETS_3 else []
    assert main(["replay", str(good_input), "--preset", preset, "--out", str(out), "-q",
                 *model]) == 0  # fmt: skip
    header = out.read_text().partition("\n")[0].split(",")
    assert tuple(header) == log_columns(3 if model else 2)


def _write(path: Path, header: list[str], rows: list[list[str]]) -> Path:
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        w.writerows(rows)
    return path


def _row(t: float, **vals: str) -> list[str]:
    r = {c: "0" for c in INPUT_COLUMNS}
    r["t"] = str(t)
    r.update(vals)
    return [r[c] for c in INPUT_COLUMNS]


BAD_INPUTS = {
    "missing column": (
        [c for c in INPUT_COLUMNS if c != "ax3"],
        [_row(0.0)[:4] + _row(0.0)[5:]],
        "ax3",
    ),
    "non-numeric": (
        list(INPUT_COLUMNS),
        [_row(0.0), _row(0.1, ax1="abc")],
        r"row 2, column 'ax1': 'abc' is not a number",
    ),
    "nan": (list(INPUT_COLUMNS), [_row(0.0), _row(0.1, b4="nan")], r"row 2, column 'b4'.*finite"),
    "infinite": (list(INPUT_COLUMNS), [_row(0.0, ax0="inf")], r"row 1, column 'ax0'"),
    "time backwards": (
        list(INPUT_COLUMNS),
        [_row(0.0), _row(0.5), _row(0.2)],
        r"row 3, column 't': time goes backwards",
    ),
    "negative time": (list(INPUT_COLUMNS), [_row(-1.0)], r"row 1, column 't'.*negative"),
    "axis out of range": (list(INPUT_COLUMNS), [_row(0.0, ax2="1.5")], r"column 'ax2'.*\[-1, 1\]"),
    "button out of range": (list(INPUT_COLUMNS), [_row(0.0, b16="2")], r"column 'b16'"),
    "short row": (list(INPUT_COLUMNS), [_row(0.0)[:10]], r"row 1 has 10 fields"),
    "no rows": (list(INPUT_COLUMNS), [], "no data rows"),
}


@pytest.mark.parametrize("case", list(BAD_INPUTS), ids=list(BAD_INPUTS))
def test_bad_input_file_names_the_problem_and_writes_nothing(case, tmp_path, capsys):
    header, rows, message = BAD_INPUTS[case]
    inp = _write(tmp_path / "bad.csv", header, rows)
    out = tmp_path / "out.csv"
    assert main(["replay", str(inp), "--preset", "sc", "--out", str(out), "-q"]) == 2
    err = capsys.readouterr().err
    assert __import__("re").search(message, err), err
    assert not out.exists()
    assert [p.name for p in tmp_path.iterdir()] == ["bad.csv"]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (
            ["--preset", "nope"],
            "unknown preset 'nope'; known presets: sc, sc-nolatch, dls, jinv, "
            "reactionless-single, reactionless-dual, symmetric, vs-upper, vs-lower",
        ),
        (["--preset", "sc", "--set", "sc.bogus=1"], "unknown --set key 'sc.bogus'; known keys:"),
        (["--preset", "sc", "--set", "sc.b0=-3"], r"sc.b0: Input should be greater than 0"),
        (["--preset", "sc", "--set", "sc.b_mode=fast"], r"sc.b_mode"),
        (["--preset", "sc", "--set", "limits.dq_max=NaN"], r"limits.dq_max"),
        (["--preset", "sc", "--set", "input.deadzone"], r"--set expects key=value"),
        (["--preset", "sc", "--set", "sim.control_dt=0.0015"], r"whole multiple"),
        (
            ["--preset", "sc", "--set", 'lower.role="compensate"', "--set", 'upper.role="hold"'],
            "needs a moving upper arm",
        ),
        (["--preset", "vs-lower", "--set", 'vs.law="fast"'], r"vs.law"),
        ([], r"operator input alone: name the modes to replay it with, --preset NAME"),
    ],
)
def test_bad_options_name_the_key_and_write_nothing(args, message, good_input, tmp_path, capsys):
    out = tmp_path / "out.csv"
    assert main(["replay", str(good_input), *args, "--out", str(out), "-q"]) == 2
    err = capsys.readouterr().err
    assert __import__("re").search(message, err), err
    assert not out.exists()


def test_missing_input_file_and_output_folder_are_clear(tmp_path, good_input, capsys):
    assert (
        main(
            [
                "replay",
                str(tmp_path / "none.csv"),
                "--preset",
                "sc",
                "--out",
                str(tmp_path / "o.csv"),
            ]
        )
        == 2
    )
    assert "cannot open input file" in capsys.readouterr().err
    assert (
        main(["replay", str(good_input), "--preset", "sc", "--out", str(tmp_path / "no" / "o.csv")])
        == 2
    )
    assert "does not exist" in capsys.readouterr().err


def test_not_a_csv_is_refused(tmp_path, capsys):
    inp = tmp_path / "x.csv"
    inp.write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00binary")
    assert main(["replay", str(inp), "--preset", "sc", "--out", str(tmp_path / "o.csv")]) == 2
    assert "x.csv" in capsys.readouterr().err


def test_a_recording_being_written_is_replayed_up_to_now_and_an_empty_one_refused(tmp_path, capsys):
    from server.recording.store import RecordingStore

    store = RecordingStore(tmp_path / "rec")
    store.ensure()
    meta = store.create("sc", 0.001)  # active: the live session's, nothing written yet
    out = tmp_path / "o.csv"
    assert main(["replay", str(store.root / meta.id), "--out", str(out), "-q"]) == 2
    assert "holds no control ticks" in capsys.readouterr().err and not out.exists()


def test_serve_refuses_a_retention_limit_of_zero_or_less(capsys):
    for gb in ("0", "-1"):
        assert main(["serve", "--keep-gb", gb]) == 2
        assert "keep_gb" in capsys.readouterr().err


def test_an_unknown_events_choice_is_refused_by_the_parser(good_input, tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["replay", str(good_input), "--events", "some", "--out", str(tmp_path / "o.csv")])
    assert exc.value.code == 2 and "invalid choice: 'some'" in capsys.readouterr().err


def test_a_recording_of_the_other_model_is_refused_naming_the_model_to_use():
    from server.control.controller import ControlConfig
    from server.errors import ConfigError
    from server.tools.replay import make_config

    start = ControlConfig(links_u=3, **PRESETS_3["redundant-vs"]).model_dump(mode="json")
    with pytest.raises(ConfigError, match="replay it with --model redundant"):
        make_config(None, [], start=start)
    cfg = make_config(None, ["sim.model_path=server/plant/trep-redundant.xml"], start=start)
    assert cfg.links_u == 3 and cfg.upper.vs == "always"


def test_commands_map_each_distinct_row_as_the_pad_mapping_does():
    from server.control.gamepad import map_input
    from server.control.tick import command_numbers
    from server.tools.replay import commands, make_config

    rng = np.random.default_rng(3)
    track = track_from_segments(SHORT * 3)
    axes, buttons = track.axes.copy(), track.buttons.copy()
    axes[::7] = rng.uniform(-1.0, 1.0, axes[::7].shape)  # rows that differ from their neighbours
    buttons[::11, 1] = 1.0  # an e-stop press now and then
    buttons[5::13, 4] = 0.0  # the deadman let go now and then
    track = type(track)(t=track.t, axes=axes, buttons=buttons)
    cfg = make_config("sc", [])
    cmds, halts = commands(track, cfg)
    want = [command_numbers(map_input(cfg.input, a, b))
            for a, b in zip(axes.tolist(), buttons.tolist(), strict=True)]  # fmt: skip
    np.testing.assert_array_equal(cmds, np.array(want))
    assert len(np.unique(cmds, axis=0)) > 8 and not halts.any()


def test_a_streamed_replay_writes_what_the_whole_log_holds(tmp_path):
    """`trep replay` streams through a few lent buffers; the file is the same bytes as
    the whole log written at once, over more pieces than there are buffers."""
    from server.recording.as_csv import StateCsvWriter, write_state_csv
    from server.tools.inputs import long_track
    from server.tools.replay import PIECE_S, make_config, run_replay, stream_replay

    track = long_track(1.5)
    cfg = make_config("sc", [])
    whole = run_replay(track, cfg)
    write_state_csv(tmp_path / "whole.csv", whole)
    writer = StateCsvWriter(tmp_path / "streamed.csv").start()
    lent = writer.buffer
    bases: list[int] = []

    def buffer(n: int) -> np.ndarray:
        rows = lent(n)
        bases.append(id(rows.base))
        return rows

    writer.buffer = buffer  # type: ignore[method-assign]
    assert stream_replay(track, cfg, writer) == len(whole)
    writer.finish()
    assert len(bases) >= track.duration / PIECE_S > StateCsvWriter.LENT
    assert len(set(bases)) <= StateCsvWriter.LENT
    assert (tmp_path / "streamed.csv").read_bytes() == (tmp_path / "whole.csv").read_bytes()


def test_a_writer_that_fails_still_hands_its_buffers_back(tmp_path, monkeypatch):
    """A write error must not leave the replay waiting for a buffer: it is reported at
    finish, and nothing is left behind."""
    import threading

    from server.errors import TrepError
    from server.recording import as_csv

    def broken(*_args, **_kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(as_csv, "state_frame", broken)
    writer = as_csv.StateCsvWriter(tmp_path / "o.csv").start()

    def produce() -> None:
        for _ in range(4 * writer.LENT):
            rows = writer.buffer(100)
            rows[:] = 0.0
            writer.add(rows)

    t = threading.Thread(target=produce, daemon=True)
    t.start()
    t.join(timeout=30)
    assert not t.is_alive(), "the producer waits for a buffer that never comes back"
    with pytest.raises(TrepError, match="disk full"):
        writer.finish()
    assert list(tmp_path.iterdir()) == []
