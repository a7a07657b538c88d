"""`trep sweep` (SPEC §8.1, §9.1): cells equal their own `trep compare`; a sweep killed
with -9 resumes where it was; a real Dask scheduler with two workers, one killed
mid-sweep, gives the local run's results; bad grids are refused before anything runs."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import polars as pl
import pytest

from server.cli import main
from server.inputfile import write_input_csv
from server.tools.inputs import long_track
from tests.conftest import report
from tests.serve_util import free_port

FIGS = ("base_peak_m", "base_rms_m", "settle_s", "tip_dir_err_p99_deg", "dq_max",
        "stall_ticks", "mismatch_ticks", "tip_path_m", "settled", "last_release_s")  # fmt: skip
GRID = ["--presets", "sc,vs-upper,jinv", "--grid", "vs.gain=12,24", "--grid", "sc.b0=60,120"]


@pytest.fixture(scope="module")
def inputs(tmp_path_factory) -> list[Path]:
    folder = tmp_path_factory.mktemp("inputs")
    paths = [folder / "a.csv", folder / "b.csv"]
    write_input_csv(paths[0], long_track(0.08, seed=3))
    write_input_csv(paths[1], long_track(0.15, seed=5))  # 9 s: a cell takes ~0.1 s
    return paths


@pytest.fixture(scope="module")
def local(inputs, tmp_path_factory) -> pl.DataFrame:
    out = tmp_path_factory.mktemp("sweep") / "local"
    args = ["sweep", *map(str, inputs), *GRID, "--out", str(out), "--jobs", "2", "-q"]
    assert main(args) == 0
    return pl.read_parquet(out / "results.parquet")


def _by_cell(frame: pl.DataFrame) -> dict[tuple, dict]:
    return {(Path(r["input"]).name, r["preset"], r["vs.gain"], r["sc.b0"]): r
            for r in frame.iter_rows(named=True)}  # fmt: skip


def test_every_cell_is_a_row_with_the_spec_columns(local, inputs):
    assert len(local) == 2 * 3 * 4
    for col in ("input", "preset", "vs.gain", "sc.b0", *FIGS, "followed", "wall_s", "worker"):
        assert col in local.columns, col
    assert local["vs.gain"].dtype == pl.Float64 and set(local["sc.b0"]) == {60.0, 120.0}
    assert len(set(local["worker"])) == 2  # both local workers took cells
    jinv = local.filter(pl.col("preset") == "jinv")
    assert not any(jinv["followed"]) and all(local.filter(pl.col("preset") == "sc")["followed"])


def test_each_cell_equals_its_own_compare_exactly(local, inputs, tmp_path):
    cells = _by_cell(local)
    for gain, b0 in ((12, 120), (24, 60)):
        out = tmp_path / f"cmp-{gain}-{b0}"
        args = ["compare", str(inputs[1]), "--presets", "sc,vs-upper", "--out", str(out),
                "--set", f"vs.gain={gain}", "--set", f"sc.b0={b0}", "-q"]  # fmt: skip
        assert main(args) == 0
        for row in json.loads((out / "summary.json").read_text()):
            cell = cells[("b.csv", row["preset"], float(gain), float(b0))]
            assert {k: cell[k] for k in FIGS} == {k: row[k] for k in FIGS}, row["preset"]


def test_the_report_maps_a_figure_over_two_keys_and_names_the_best_cells(local, tmp_path, inputs):
    out = tmp_path / "r"
    assert main(["sweep", str(inputs[0]), *GRID, "--out", str(out), "--jobs", "1", "-q"]) == 0
    html = (out / "report.html").read_text()
    assert "Best cells: base peak [mm]" in html and 'src="map-base_peak_m-vs-upper.png"' in html
    assert "did not follow the stick" in html  # jinv, left out of the rankings
    assert (out / "map-settle_s-sc.png").read_bytes()[:4] == b"\x89PNG"
    assert str(tmp_path) not in html  # no absolute paths


def _sweep_cmd(inputs, out, *extra) -> list[str]:
    trep = str(Path(sys.executable).with_name("trep"))
    return [trep, "sweep", *map(str, inputs), *GRID, "--out", str(out), *extra]


def test_a_sweep_killed_mid_way_resumes_and_runs_only_what_is_missing(local, inputs, tmp_path):
    out = tmp_path / "killed"
    proc = _start(_sweep_cmd(inputs, out, "--jobs", "1"))
    t_end = time.monotonic() + 120
    while len(list((out / "cells").glob("*.json"))) < 5:
        assert proc.poll() is None and time.monotonic() < t_end, "no cells in 120 s"
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)  # the sweep and its cluster, at once
    proc.wait(timeout=30)
    kept = len(list((out / "cells").glob("*.json")))
    assert 5 <= kept < 24 and not (out / "results.parquet").exists()
    again = subprocess.run(_sweep_cmd(inputs, out, "--jobs", "2"), capture_output=True,
                           text=True, timeout=300)  # fmt: skip
    assert again.returncode == 0, again.stderr[-3000:]
    assert f"{kept} already in {out}, {24 - kept} to run" in again.stderr
    assert f"sweep: {24 - kept}/{24 - kept} cells, 100 %, ETA" in again.stderr  # progress
    resumed = _by_cell(pl.read_parquet(out / "results.parquet"))
    for key, row in _by_cell(local).items():
        assert {k: resumed[key][k] for k in FIGS} == {k: row[k] for k in FIGS}, key


def _start(cmd: list[str]) -> subprocess.Popen:
    return subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)  # fmt: skip


def _workers_so_far(out: Path) -> set[str]:
    found = set()
    for path in (out / "cells").glob("*.json"):
        try:
            found.add(json.loads(path.read_text())["worker"])
        except (OSError, ValueError):  # (being written)
            pass
    return found


def test_a_dask_cluster_with_a_worker_killed_mid_sweep_gives_the_local_results(
    local, inputs, tmp_path
):
    """A real scheduler and two workers on loopback (`dask scheduler`, `dask worker`, no
    nanny: a killed worker stays dead); one is killed with -9 once cells arrive."""
    dask = str(Path(sys.executable).with_name("dask"))
    port = free_port()
    address = f"tcp://127.0.0.1:{port}"
    procs = [_start([dask, "scheduler", "--host", "127.0.0.1", "--port", str(port),
                     "--no-dashboard"])]  # fmt: skip
    try:
        for _ in range(2):
            procs.append(_start([dask, "worker", address, "--nthreads", "1", "--no-nanny",
                                 "--no-dashboard", "--host", "127.0.0.1"]))  # fmt: skip
        from distributed import Client

        with Client(address, timeout="60s") as probe:  # both workers in before the sweep
            probe.wait_for_workers(2, timeout=60)
        out = tmp_path / "dask"
        sweep = _start(_sweep_cmd(inputs, out, "--dask", address))
        procs.append(sweep)
        t_end = time.monotonic() + 120
        while len(_workers_so_far(out)) < 2:  # each has finished a cell: now lose one
            assert sweep.poll() is None and time.monotonic() < t_end, sweep.stderr
            time.sleep(0.02)
        os.killpg(procs[1].pid, signal.SIGKILL)  # a worker lost mid-sweep
        assert len(list((out / "cells").glob("*.json"))) < 24  # (with cells still to run)
        err = sweep.communicate(timeout=300)[1]
        assert sweep.returncode == 0, err[-3000:]
        got = pl.read_parquet(out / "results.parquet")
        counts = got["worker"].value_counts()
        report("sweep_dask", {"cells_by_worker": dict(counts.iter_rows()),
                              "stderr": err.splitlines()[-8:]})  # fmt: skip
        assert len(counts) == 2  # both took cells; the survivor ran the lost one's again
        ran = _by_cell(got)
        for key, row in _by_cell(local).items():
            assert {k: ran[key][k] for k in FIGS} == {k: row[k] for k in FIGS}, key
    finally:
        for p in procs:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait(timeout=30)


@pytest.mark.parametrize(
    ("grid", "message"),
    [
        (["vs.gian=1,2"], "--grid vs.gian=1"),
        (["vs.gain=10,-5"], "--grid vs.gain=-5"),
        (["vs.gain="], "give KEY=V1,V2"),
        (["vs.gain=1,,2"], "no empty value"),
        (["vs.gain=1,1"], "a value is given twice"),
        (["vs.gain=1", "vs.gain=2"], "the key is given twice"),
        (["sc.b_mode=tracking,warp"], "--grid sc.b_mode=warp"),
        (["sim.model_path=x.xml"], "the model is --model"),
    ],
)
def test_bad_grids_exit_2_naming_the_key_before_anything_runs(inputs, tmp_path, capsys, grid,
                                                              message):  # fmt: skip
    out = tmp_path / "never"
    args = ["sweep", str(inputs[0]), "--presets", "sc", "--out", str(out), "-q"]
    assert main([*args, *(a for g in grid for a in ("--grid", g))]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_an_unreachable_scheduler_and_a_foreign_folder_are_refused(inputs, tmp_path, capsys,
                                                                   monkeypatch):  # fmt: skip
    from server.tools import sweep

    monkeypatch.setattr(sweep, "CONNECT_TIMEOUT", "1s")
    args = ["sweep", str(inputs[0]), "--presets", "sc", "-q"]
    dead = f"tcp://127.0.0.1:{free_port()}"
    assert main([*args, "--out", str(tmp_path / "a"), "--dask", dead]) == 2
    assert f"cannot reach the Dask scheduler at {dead}" in capsys.readouterr().err
    foreign = tmp_path / "b"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    assert main([*args, "--out", str(foreign)]) == 2
    assert "holds no sweep" in capsys.readouterr().err
    assert main([*args, "--out", str(tmp_path / "a"), "--grid", "vs.gain=3"]) == 2
    assert "holds another sweep" in capsys.readouterr().err
    assert np.all([p.name != "results.parquet" for p in (tmp_path / "a").iterdir()])


def test_the_redundant_model_sweeps_its_own_presets(inputs, tmp_path, capsys, caplog,
                                                    monkeypatch):  # fmt: skip
    from distributed import LocalCluster

    # (and a local cluster whose close times out, as one hung in CI: the sweep ends)
    real_close, timeouts = LocalCluster.close, []

    def close_timing_out(self, timeout=None):
        real_close(self, timeout=timeout)
        timeouts.append(timeout)
        raise TimeoutError("the cluster did not close")

    monkeypatch.setattr(LocalCluster, "close", close_timing_out)
    out = tmp_path / "r3"
    args = ["sweep", str(inputs[0]), "--model", "redundant", "--presets", "redundant-vs",
            "--grid", "redundant.hold_gain=20,40", "--out", str(out), "--jobs", "1"]  # fmt: skip
    assert main(args) == 0
    assert timeouts and all(t is not None and 0 < t <= 60 for t in timeouts), timeouts
    assert "did not close within" in caplog.text
    got = pl.read_parquet(out / "results.parquet")
    assert got["redundant.hold_gain"].to_list() == [20.0, 40.0] and all(got["followed"])
    assert main([*args[:5], "sc", *args[6:], "-q"]) == 2  # the other model's preset
    assert "redundant" in capsys.readouterr().err
