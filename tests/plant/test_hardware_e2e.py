"""End to end over real loopback sockets: `trep serve --plant hardware` against
`trep emulator`.  The arm moves as on the sim backend (within the quantisation and
latency of the link), 10 % packet loss is ridden through, and a dead box is a
reported fault with zero commands within the watchdog time, cleared only by a reset."""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import polars as pl
import pytest
from websockets.sync.client import connect

from server.cli import main
from server.recording.store import I_CMD_LAG, RecordingStore
from tests.conftest import report
from tests.serve_util import ServerProcess, drive, pad_frame

PUSH = (0.0, -0.8, 0.0, 0.0)
# The emulator shares this VM with the console: link times that ride through the VM's
# stalls (a real I/O box does not stall); everything else is the shipped calibration.
VM_CAL = Path(__file__).with_name("shared_vm_calibration.toml")
WATCHDOG_S = 0.3


class Emulator:
    def __init__(self, log_path: Path, *args: str) -> None:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", 0))
            self.port = s.getsockname()[1]
        trep = shutil.which("trep") or str(Path(sys.executable).with_name("trep"))
        self.log_path = log_path
        with log_path.open("w") as log:  # the child holds its own copy of the handle
            self.proc = subprocess.Popen(
                [trep, "emulator", "--listen", f"127.0.0.1:{self.port}", *args],
                stdout=log,
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )
        t_end = time.monotonic() + 30
        while "emulator on udp" not in log_path.read_text():
            assert self.proc.poll() is None, log_path.read_text()
            assert time.monotonic() < t_end, "the emulator did not start"
            time.sleep(0.1)

    def stop(self) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait(5)


def host_args(emu: Emulator) -> list[str]:
    """A host's options for the emulated box: the hardware plant at its port, its
    calibration."""
    return ["--plant", "hardware", "--io", f"127.0.0.1:{emu.port}", "--calibration", str(VM_CAL)]


@contextlib.contextmanager
def hardware_rig(tmp_path: Path, *emulator_args: str):
    """`trep emulator` and `trep serve --plant hardware` against it, both stopped after."""
    emu = Emulator(tmp_path / "emulator.log", "--calibration", str(VM_CAL), *emulator_args)
    srv = ServerProcess(tmp_path / "serve.log", 180, *host_args(emu))
    try:
        srv.wait_healthy()
        yield emu, srv
    finally:
        srv.stop()
        emu.stop()


@pytest.fixture
def rig(request, tmp_path):
    with hardware_rig(tmp_path, *getattr(request, "param", ())) as pair:
        yield pair


def _box_said(srv: ServerProcess, rec_id: str) -> dict[float, float]:
    """The recording's io_cmd_lag (which command the box said drove each step): the
    share of the ticks at each value, NaN (no fresh status: the reading held) as -1."""
    lag = RecordingStore(srv.recordings).rows(rec_id)[:, I_CMD_LAG]
    values, counts = np.unique(np.nan_to_num(lag, nan=-1.0), return_counts=True)
    return {float(v): float(c) / len(lag) for v, c in zip(values, counts, strict=True)}


def _session(srv: ServerProcess, tmp_path: Path) -> tuple[pl.DataFrame, np.ndarray, dict]:
    """Drive a session, end it, and replay its recording on the sim: (recorded, replayed,
    the loop's status with the box's word on each step as `said`)."""
    with connect(f"ws://127.0.0.1:{srv.port}/ws", open_timeout=10) as ws:
        ws.recv()
        seq = drive(ws.send, 1, 0.3)
        seq = drive(ws.send, seq, 1.2, PUSH, deadman=True)
        drive(ws.send, seq, 0.5)
    status = srv.get("/api/state")["status"]
    rec_id = srv.get("/api/health")["recording"]["recording"]
    srv.post("/api/control/restart")
    mcap = tmp_path / "hw.mcap"
    with urllib.request.urlopen(f"{srv.url}/api/recordings/{rec_id}.mcap", timeout=60) as r:
        mcap.write_bytes(r.read())
    with urllib.request.urlopen(f"{srv.url}/api/recordings/{rec_id}.csv", timeout=60) as r:
        recorded = pl.read_csv(r.read())
    out = tmp_path / "sim.csv"
    assert main(["replay", str(mcap), "--preset", "sc", "--out", str(out), "-q"]) == 0
    return recorded, pl.read_csv(out).to_numpy(), {**status, "said": _box_said(srv, rec_id)}


def _worst(recorded: pl.DataFrame, replayed: np.ndarray, col: str, cols: list[str]) -> float:
    return float(np.max(np.abs(recorded[col].to_numpy() - replayed[:, cols.index(col)])))


def _lag(recorded: pl.DataFrame, replayed: np.ndarray, col: str, cols: list[str]):
    """(ticks, worst error) of the time shift that best aligns the hardware run with the
    sim: the link's latency shows as a lag of a few ticks."""
    a, b = recorded[col].to_numpy(), replayed[:, cols.index(col)]
    best = (0, np.inf)
    for k in range(21):
        err = float(np.max(np.abs(a[k:] - b[: len(b) - k])))
        if err < best[1]:
            best = (k, err)
    return best


@pytest.mark.wallclock("the UDP link timing (loss, watchdog, delay) against the emulator")
def test_the_console_on_the_hardware_backend_moves_the_arm_like_the_sim(rig, tmp_path):
    emu, srv = rig
    # The plants bring their compiled read and write in the built libraries: neither the
    # control process on the hardware plant nor the emulator loads numba.
    for pid in (srv.get("/api/health")["control"]["pid"], emu.proc.pid):
        maps = Path(f"/proc/{pid}/maps").read_text().splitlines()
        assert not [m for m in maps if "-packages/numba" in m or "-packages/llvmlite" in m], pid
    recorded, replayed, status = _session(srv, tmp_path)
    cols = recorded.columns
    travel = float(np.ptp(recorded["q_u2"].to_numpy()))
    worst = {c: _worst(recorded, replayed, c, cols) for c in ("q_u1", "q_u2", "q_l1", "q_l2")}
    lag, aligned = _lag(recorded, replayed, "q_u2", cols)
    link = {k: status[k] for k in status if k.startswith("io_") or k == "plant_fault"}
    report(
        "hardware-vs-sim",
        {"travel_q_u2": travel, **worst, "lag_ticks": lag, "q_u2_aligned": aligned, **link},
    )
    assert travel > 0.3  # the arm really moved
    assert status["plant_fault"] == 0
    # the box named the command it applied on the ticks, and (the host locked to its
    # beat) it was the one sent a tick before on nearly all (2495 of 2495 alone)
    assert status["said"].get(1.0, 0.0) > 0.9, status["said"]
    # no truth on hardware: the log's base state is the observer's estimate (finite),
    # never the raw gauge and NaN (docs/columns.md)
    np.testing.assert_array_equal(recorded["x_b"].to_numpy(), recorded["xb_est"].to_numpy())
    np.testing.assert_array_equal(recorded["dx_b"].to_numpy(), recorded["dxb_est"].to_numpy())
    assert np.isfinite(recorded["dx_b"].to_numpy()).all()
    assert max(worst["q_l1"], worst["q_l2"]) < 1e-4  # the held arm: within a count
    # The hardware run lags the sim by the link's latency (the status one way, the
    # command the other: a few ticks); shifted by that, they agree closely: on a calm
    # machine 0.0016 rad over 1.65 rad of travel (test-artifacts/hardware-vs-sim.json).
    # Both ends keep real time, so a host stall of tens of ms on this shared VM (one
    # CI run: 0.074 rad aligned) holds a command longer on one side than the other.
    # Like the suite's other timing-bound checks this one guards against a collapse
    # (a wrong sign, a dropped axis, a frozen arm) and reports the figure.
    assert lag <= 10, (lag, aligned, worst)
    assert aligned < 0.1 * travel, (lag, aligned, worst)
    assert worst["q_u2"] < 0.2 * travel, worst


@pytest.mark.wallclock("the UDP link timing (loss, watchdog, delay) against the emulator")
@pytest.mark.parametrize("rig", [("--loss", "0.1", "--seed", "5")], indirect=True)
def test_ten_percent_packet_loss_is_ridden_through(rig, tmp_path):
    _emu, srv = rig
    recorded, replayed, status = _session(srv, tmp_path)
    worst = _worst(recorded, replayed, "q_u2", recorded.columns)
    report(
        "hardware-loss-10pct",
        {
            "worst_q_u2": worst,
            **{k: status[k] for k in status if k.startswith("io_") or k == "plant_fault"},
        },
    )
    assert status["plant_fault"] == 0
    assert status["io_lost"] > 100  # really lost, and counted
    # a lost status holds the reading, and the recording says that tick's step unknown
    # (-1 here); a lost command has the box apply the one before (2)
    said = status.pop("said")
    assert 0.05 < said.get(-1.0, 0.0) < 0.2 and said.get(1.0, 0.0) > 0.6, said
    assert said.get(2.0, 0.0) > 0.02, said
    travel = float(np.ptp(recorded["q_u2"].to_numpy()))
    assert travel > 0.3
    assert worst < 0.2 * travel  # 0.005 rad on a calm machine; a collapse guard here


@pytest.mark.wallclock("the UDP link timing (loss, watchdog, delay) against the emulator")
def test_a_dead_box_stops_the_arms_within_the_watchdog_and_needs_a_reset(rig):
    emu, srv = rig
    with connect(f"ws://127.0.0.1:{srv.port}/ws", open_timeout=10) as ws:
        ws.recv()
        seq = drive(ws.send, 1, 0.3)
        t_end = time.monotonic() + 3.0  # (a loaded machine may take a while to arm)
        while abs(srv.get("/api/state")["dq_cmd_u2"]) <= 0.1:
            assert time.monotonic() < t_end, ("the arm never moved", srv.get("/api/state"))
            seq = drive(ws.send, seq, 0.1, PUSH, deadman=True)
        os.killpg(emu.proc.pid, signal.SIGSTOP)  # the box goes silent
        t0 = time.monotonic()
        while True:
            ws.send(pad_frame(seq, PUSH, deadman=True))
            seq += 1
            s = srv.get("/api/state")
            if s["status"]["plant_fault"] and all(
                s[f"dq_cmd_{j}"] == 0.0 for j in ("u1", "u2", "l1", "l2")
            ):
                break
            assert time.monotonic() - t0 < 2.0, s["status"]
        took = time.monotonic() - t0
        health = srv.get("/api/health")
        assert health["status"] == "degraded"
        assert health["plant_status"]["fault"] == "I/O box silent"
        os.killpg(emu.proc.pid, signal.SIGCONT)  # the box is back...
        seq = drive(ws.send, seq, 0.5, PUSH, deadman=True)
        s = srv.get("/api/state")
        assert s["status"]["plant_fault"] == 1 and s["dq_cmd_u2"] == 0.0  # ...still stopped
        assert s["status"]["io_silent_ms"] < 150
        away = s["q_u2"]
        srv.post("/api/reset")  # the operator's deliberate reset: the arm travels home
        t_end = time.monotonic() + 15.0
        peak = 0.0
        seq = drive(ws.send, seq, 0.1)
        while (s := srv.get("/api/state"))["homing"]:  # through the loop, as on the sim
            peak = max(peak, abs(s["dq_u2"]), abs(s["dq_u1"]))
            seq = drive(ws.send, seq, 0.05)  # deadman let go meanwhile
            assert time.monotonic() < t_end, "the hardware arm did not reach home"
        assert s["status"]["plant_fault"] == 0 and s["estop"] == 0
        assert abs(s["q_u2"]) < 2e-3 < abs(away)  # home (u2 = 0), from where it was
        assert 0.2 < peak <= 0.6  # at the homing speed (0.5 rad/s), not a jump
        seq = drive(ws.send, seq, 0.4, PUSH, deadman=True)
        s = srv.get("/api/state")
        assert abs(s["dq_cmd_u2"]) > 0.1 and s["homing"] == 0  # the operator drives again
    report("hardware-dead-box", {"seconds_to_zero_command": took,
                                 "homing_peak_joint_speed_rad_s": peak})  # fmt: skip
    rec_id = srv.get("/api/health")["recording"]["recording"]
    events = (srv.recordings / rec_id / "events.jsonl").read_text().splitlines()
    faults = [json.loads(e) for e in events if '"fault"' in e]
    assert [f["name"] for f in faults][:2] == ["I/O box silent", "cleared"]  # recorded
    assert took < WATCHDOG_S  # within the box's watchdog (the host's fault time is shorter)
