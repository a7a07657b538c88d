"""`trep calibrate --plant hardware` (SPEC §14) through the I/O-box emulator: a robot that
is not its model behind the UDP protocol, the excitation driven through a console's live
loop, its recording fitted; the known perturbations recovered within their intervals."""

from __future__ import annotations

import json
import socket

import mujoco
import numpy as np
import polars as pl
import pytest

from server.cli import main
from tests.conftest import report
from tests.identify.test_identify import TARGET, TRUTH, _truth
from tests.machine_lock import MACHINE
from tests.plant.test_hardware_e2e import VM_CAL, Emulator, host_args


@pytest.mark.wallclock("a real-time calibration run through the emulated I/O box over UDP")
@pytest.mark.alone  # (the emulated box's clock needs its core)
def test_a_calibration_run_through_the_emulator_recovers_the_truth(
    tmp_path, capsys, request, monkeypatch
):
    # (the machine is held alone for the real-time run only: the fit after it is not
    # timed; the run below is quiet, so its progress lines are this hook's alone)
    import server.cli.identify as cli

    def on(message: str) -> None:
        if "calibrate: fitting" in message:
            MACHINE.share()

    monkeypatch.setattr(cli, "_say", lambda _quiet: on)
    truth = _truth(tmp_path)
    emu = Emulator(tmp_path / "emulator.log", "--calibration", str(VM_CAL), "--model", str(truth))
    out = tmp_path / "fit"
    try:
        rc = main(["calibrate", *host_args(emu), "--duration", "60", "--out", str(out), "-q"])
    finally:
        emu.stop()
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    doc = json.loads(captured.out)
    run = pl.read_csv(doc["recording"])
    said = _box_said(run["io_cmd_lag"].to_numpy())
    report(
        f"calibrate-hardware-{getattr(request.node, 'execution_count', 1)}",  # (each kept)
        {**{n: doc[n] for n in TRUTH}, "fit_s": doc["seconds"], "box_said": said},
    )
    for n, v in TRUTH.items():
        p = doc[n]
        assert p["identifiable"] and p["lo"] <= v <= p["hi"], (n, p, v, said)
        assert abs(p["value"] - v) / v < TARGET[n], (n, p, said)
    for s, before in doc["residual_before"].items():
        assert doc["residual_after"][s] <= before, s
    model = mujoco.MjModel.from_xml_path(str(out / "model.xml"))
    assert model.jnt_stiffness[0] == pytest.approx(doc["base.stiffness"]["value"], rel=1e-5)
    assert (out / "calibration.toml").is_file() and (out / "report.html").is_file()
    assert run.height >= 59_000  # the whole minute, recorded at 1 kHz by the host
    assert run["dq_cmd_u1"].abs().max() > 0.1


def _box_said(lag: np.ndarray) -> dict[str, float]:
    """What the run's CSV says of the box (io_cmd_lag): the ticks at each lag, the held
    readings (NaN) and their longest run, which a stall of the box or the host shows."""
    held = np.isnan(lag)
    edges = np.diff(np.concatenate([[0], held.astype(int), [0]]))
    runs = np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1)
    values, counts = np.unique(lag[~held], return_counts=True)
    return {
        **{f"lag_{v:g}": int(c) for v, c in zip(values, counts, strict=True)},
        "held": int(held.sum()),
        "held_longest": int(runs.max()) if len(runs) else 0,
    }


def test_bad_hardware_calibrations_are_named_and_start_nothing(tmp_path, capsys):
    out = tmp_path / "out"
    for args, says in [
        ([], "needs --io HOST:PORT"),
        (["--io", "127.0.0.1:5005", "--plant-model", "testbed-like"], "the robot itself"),
        (["--io", "127.0.0.1:5005", "--duration", "5"], "lasts 60 to 120 s"),
    ]:
        assert main(["calibrate", "--plant", "hardware", "--out", str(out), "-q", *args]) == 2
        assert says in capsys.readouterr().err, args
    assert main(["calibrate", "--io", "127.0.0.1:5005", "--out", str(out), "-q"]) == 2
    assert "the hardware plant's" in capsys.readouterr().err
    assert not out.exists()


def test_no_box_answering_is_named_with_what_to_do_and_writes_nothing(tmp_path, capsys):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:  # (a port nobody serves)
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    out = tmp_path / "out"
    args = ["calibrate", "--plant", "hardware", "--io", f"127.0.0.1:{port}", "--duration", "60"]
    assert main([*args, "--out", str(out), "-q"]) == 2
    err = capsys.readouterr().err
    assert "no I/O box answers" in err and "trep emulator" in err, err
    assert not out.exists()
