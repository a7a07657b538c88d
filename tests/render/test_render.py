"""`trep render` (SPEC §7): a short recording to an MP4, decoded back: its size, its
frames, motion where the arm moved and none where it was still, the e-stop's caption
at its time; bad input named with nothing written."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from server.cli import main
from server.inputfile import InputTrack, SessionEvent
from server.recording.as_csv import write_state_csv
from server.tools.replay import make_config, run_replay

FPS, SECONDS, STOP_S = 10.0, 6.0, 4.0


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Path:
    """Still for 1 s, the upper arm driven 1-3 s, still again, an e-stop at 4 s."""
    t = np.arange(0.0, SECONDS, 0.01)
    axes, buttons = np.zeros((len(t), 4)), np.zeros((len(t), 17))
    buttons[(t >= 0.5) & (t < 3.0), 4] = 1.0
    axes[(t >= 1.0) & (t < 3.0), 1] = 0.6  # the tip comes in from the stretched home
    track = InputTrack(t=t, axes=axes, buttons=buttons,
                       events=(SessionEvent(round(STOP_S / 0.001), estop=True),))  # fmt: skip
    rows = run_replay(track, make_config("sc", []))
    path = tmp_path_factory.mktemp("rec") / "drive.csv"
    write_state_csv(path, rows)
    return path


def _render(rec: Path, out: Path, *more: str) -> int:
    return main(["render", str(rec), "--out", str(out), "--size", "640x360",
                 "--fps", str(FPS), "-q", *more])  # fmt: skip


def test_a_recording_renders_and_decodes_back(recording, tmp_path):
    import imageio.v3 as iio

    out = tmp_path / "drive.mp4"
    assert _render(recording, out) == 0
    frames = np.stack(list(iio.imiter(out)))
    assert frames.shape[1:] == (360, 640, 3)
    assert abs(len(frames) - SECONDS * FPS) <= 1
    view = frames[:, 30:270].astype(int)  # the robot's view, between the bar and the strip
    change = [np.abs(view[i + 1] - view[i]).mean() for i in range(len(view) - 1)]
    still = np.mean(change[: int(0.8 * FPS)])  # before the drive
    moving = np.mean(change[int(1.2 * FPS) : int(2.8 * FPS)])
    assert moving > 5 * max(still, 0.05), (still, moving)
    # the e-stop's caption (red text on the bar, right half) from its time, not before
    band = frames[:, :30, 320:].astype(int)
    red = [int(np.sum((b[..., 0] > 150) & (b[..., 1] < 90) & (b[..., 2] < 90))) for b in band]
    k = int(STOP_S * FPS)
    assert max(red[: k - 2]) == 0 and min(red[k + 1 : k + 5]) > 5, red


def test_from_to_and_speed_set_the_frames(recording, tmp_path):
    import imageio.v3 as iio

    out = tmp_path / "part.mp4"
    assert _render(recording, out, "--from", "1", "--to", "3", "--speed", "2") == 0
    assert abs(len(list(iio.imiter(out))) - 2 / 2 * FPS) <= 1


@pytest.mark.parametrize(
    ("args", "says"),
    [
        (["--size", "0x0"], "--size 0x0"),
        (["--size", "9000x9000"], "--size 9000x9000"),
        (["--size", "big"], "WxH"),
        (["--from", "99"], "--from 99"),
        (["--fps", "0"], "--fps 0"),
    ],
)
def test_bad_options_are_named_and_write_nothing(recording, tmp_path, capsys, args, says):
    out = tmp_path / "x.mp4"
    assert _render(recording, out, *args) == 2
    assert says in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def test_bad_files_are_named(recording, tmp_path, capsys):
    foreign = tmp_path / "notes.txt"
    foreign.write_text("hello")
    for rec, out, says in [(tmp_path / "none.csv", tmp_path / "a.mp4", "no such recording"),
                           (foreign, tmp_path / "b.mp4", "a §8.2 .csv"),
                           (recording, tmp_path / "nowhere" / "c.mp4", "does not exist"),
                           (recording, tmp_path / "d.avi", "an .mp4")]:  # fmt: skip
        assert _render(rec, out) == 2
        assert says in capsys.readouterr().err
        assert not out.exists()


def test_ctrl_c_leaves_no_file(recording, tmp_path):
    out = tmp_path / "long.mp4"
    proc = subprocess.Popen([sys.executable, "-m", "server.cli", "render", str(recording),
                             "--out", str(out), "--fps", "30", "--speed", "0.1"],
                            stderr=subprocess.PIPE, text=True)  # fmt: skip
    assert proc.stderr is not None
    for line in proc.stderr:  # under way: frames are being written
        if "render:" in line and "(0/" not in line:
            break
    time.sleep(0.5)
    proc.send_signal(signal.SIGINT)
    proc.wait(30)
    assert proc.returncode != 0
    assert list(tmp_path.iterdir()) == []
