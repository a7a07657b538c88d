"""Identification takes the I/O box's word on which command drove each step (SPEC §14,
docs/hardware-protocol.md): a host that misses the box's tick now and then, or a box
whose status comes late, changes the lag from tick to tick, and the recording says so
(io_cmd_lag).  Held against the protocol's one tick instead, the same run misfits."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import polars as pl
import pytest

from server.identify.data import Measured, _from_columns, load
from server.identify.excitation import SETTINGS
from server.identify.fit import identify
from server.identify.params import IdentifyError
from server.plant.calibration import load_calibration
from server.plant.sim import DEFAULT_MODEL, SimConfig, SimPlant
from tests.identify.test_identify import TARGET, TRUTH, _record, _truth

J = ("u1", "u2", "l1", "l2")
NAMES = ("base.stiffness", "base.damping", "payload.u")


def _host_commands(tmp: Path) -> tuple[Path, np.ndarray]:
    """The truth, and a host's commands (a calibration run's) to drive it with."""
    truth = _truth(tmp)
    host = pl.read_csv(_record(tmp, truth, SETTINGS, "host.csv"))
    return truth, np.column_stack([host[f"dq_cmd_{j}"].to_numpy() for j in J])


def _drive(truth: Path, h: np.ndarray, applied: np.ndarray, seed: int) -> tuple[np.ndarray, ...]:
    """The truth's encoders and gauge at each tick, each step driven by row applied[i]'s
    command (what the box did)."""
    plant = SimPlant(SimConfig(model_path=DEFAULT_MODEL, plant_model=truth, seed=seed))
    plant.configure()
    plant.activate()
    q, defl = np.zeros((len(h), 4)), np.zeros(len(h))
    for i, k in enumerate(applied):
        r = plant.read()
        q[i], defl[i] = r.q, r.defl
        plant.write(h[k])
    return q, defl


def _columns(h: np.ndarray, q: np.ndarray, defl: np.ndarray, said: np.ndarray) -> dict:
    """The columns the host records, io_cmd_lag with them."""
    return {
        "t": np.arange(len(h)) * 0.001,
        "defl_meas": defl,
        "io_cmd_lag": said,
        **{f"q_{j}": q[:, k] for k, j in enumerate(J)},
        **{f"dq_cmd_{j}": h[:, k] for k, j in enumerate(J)},
    }


def _through_a_jittery_box(tmp: Path, seed: int) -> dict[str, np.ndarray]:
    """A host's commands (a calibration run's) through a box on the truth: 5 % of the
    steps driven by the command a tick newer, 5 % a tick older, 2.5 % of the readings
    held (no fresh status: the host does not know that step's command, and the box
    took the usual one).  The columns the host records, io_cmd_lag with them."""
    truth, h = _host_commands(tmp)
    n = len(h)
    rng = np.random.default_rng(seed)
    lag = rng.choice([0, 1, 2], size=n, p=[0.05, 0.9, 0.05])
    held = rng.random(n) < 0.025
    held[0] = False
    lag[held] = 1
    q, defl = _drive(truth, h, np.maximum(np.arange(n) - lag, 0), seed)
    said = lag.astype(float)
    for i in np.flatnonzero(held):  # (in order: a run of them holds the first's)
        q[i], defl[i], said[i] = q[i - 1], defl[i - 1], np.nan
    return _columns(h, q, defl, said)


def test_the_commands_each_step_took_are_the_ones_the_box_named():
    cmd = np.arange(6.0)[:, None] * np.ones(4)
    z = np.zeros(6)
    m = Measured("m", 0.001, z, cmd, np.zeros((6, 4)), z, 1, J, np.array([1, 0, 2, np.nan, 1, 1]))
    np.testing.assert_array_equal(m.applied[:, 0], [0, 1, 0, 2, 3, 4])
    assert np.array_equal(
        Measured("m", 0.001, z, cmd, cmd, z, 1, J).applied[:, 0], [0, 0, 1, 2, 3, 4]
    )


def test_held_readings_are_drawn_between_the_fresh_ones(tmp_path):
    n = 12_000  # (12 s: identification reads no shorter run)
    cols = {
        "t": np.arange(n) * 0.001,
        "defl_meas": np.arange(n) * 1e-6,
        "io_cmd_lag": np.ones(n),
        **{f"q_{j}": np.arange(n) * 0.01 for j in J},
        **{f"dq_cmd_{j}": np.full(n, 0.1) for j in J},
    }
    for c in ("defl_meas", "q_u2"):
        cols[c][[5, 6, 12]] = cols[c][[4, 4, 11]]  # (the host held the last reading)
    cols["io_cmd_lag"][[5, 6, 12]] = np.nan
    m = _from_columns("m", cols, 0.001, 1, J)
    np.testing.assert_allclose(m.q[:, 1], np.arange(n) * 0.01)
    np.testing.assert_allclose(m.defl, np.arange(n) * 1e-6)
    assert m.applied[5, 0] == 0.1  # (a held row's step: the plant's lag, the box silent)
    # the same as a recording's CSV (its download through the box carries the column):
    # its lag is the box's where it said nothing (no --command-lag needed)
    path = tmp_path / "run.csv"
    pl.DataFrame(cols).write_csv(path)
    m = load(path)
    assert m.lag == 1 and np.array_equal(np.isnan(m.io_lag), np.isnan(cols["io_cmd_lag"]))
    np.testing.assert_allclose(m.q[:, 1], np.arange(n) * 0.01)
    for bad in (-1.0, 1.5, 11.0):  # (a hand-edited file: named, nothing fitted)
        cols["io_cmd_lag"][7] = bad
        with pytest.raises(IdentifyError, match=f"io_cmd_lag holds {bad:g}: a count of ticks"):
            _from_columns("m", cols, 0.001, 1, J)


@pytest.mark.parametrize("seed", [0, 1])
def test_a_jittery_box_is_identified_on_its_word_and_misfit_without_it(tmp_path, seed):
    cols = _through_a_jittery_box(tmp_path, seed)
    said = identify([_from_columns("said", cols, 0.001, 1, J)], DEFAULT_MODEL,
                    load_calibration(), NAMES)  # fmt: skip
    for n in NAMES:
        p = said.params[n]
        assert p["identifiable"] and p["lo"] <= TRUTH[n] <= p["hi"], (n, p)
        assert abs(p["value"] - TRUTH[n]) / TRUTH[n] < TARGET[n] / 4, (n, p)
    # the encoders' residual at their quantum's and the servos' noise (~14 µrad)
    assert max(said.residual_after[f"q_{j}"] for j in J) < 2.5e-5, said.residual_after
    # the same run held against the protocol's one tick on every step
    plain = {k: v for k, v in cols.items() if k != "io_cmd_lag"}
    nominal = identify([_from_columns("nominal", plain, 0.001, 1, J)], DEFAULT_MODEL,
                       load_calibration(), NAMES)  # fmt: skip
    worst = max(nominal.residual_after[f"q_{j}"] for j in ("u1", "u2"))
    assert worst > 3 * max(said.residual_after[f"q_{j}"] for j in ("u1", "u2")), worst
    k_said, k_nom = said.params["base.stiffness"], nominal.params["base.stiffness"]
    assert k_nom["hi"] - k_nom["lo"] > 3 * (k_said["hi"] - k_said["lo"]), (k_nom, k_said)


def _through_a_stalling_host(tmp: Path, seed: int) -> tuple[dict, dict]:
    """A calibration run through a box on time and a host descheduled now and then (every
    ~0.3 s, 2 or 3 ticks): through each stall the box applies the last command it got;
    the late tick and its catch-up ticks then find the stall's statuses waiting.  The
    columns as the host records them taking each status in its turn (HardwarePlant), and
    as it would taking the newest (the late row reads the stall's last status, the
    catch-up rows hold it)."""
    truth, h = _host_commands(tmp)
    n = len(h)
    rng = np.random.default_rng(seed)
    applied = np.maximum(np.arange(n) - 1, 0)  # the row whose command drove each tick
    stalls, r = [], 50
    while (r := r + int(rng.integers(150, 450))) < n - 200:
        stalls.append((r, int(rng.integers(2, 4))))
        applied[r : r + stalls[-1][1]] = r - 1
    q, defl = _drive(truth, h, applied, seed)
    turn = _columns(h, q, defl, (np.arange(n) - applied).astype(float))
    q2, d2, said = q.copy(), defl.copy(), np.ones(n)
    for r0, length in stalls:
        q2[r0 : r0 + length], d2[r0 : r0 + length] = q[r0 + length - 1], defl[r0 + length - 1]
        said[r0 + 1 : r0 + length] = np.nan
    newest = _columns(h, q2, d2, said)
    return turn, newest


def test_a_host_that_stalls_is_identified_when_it_takes_each_status_in_its_turn(tmp_path):
    turn, newest = _through_a_stalling_host(tmp_path, 1)
    cal = load_calibration()
    fits = {
        name: identify([_from_columns(name, cols, 0.001, 1, J)], DEFAULT_MODEL, cal, NAMES)
        for name, cols in (("turn", turn), ("newest", newest))
    }
    for n in NAMES:
        p = fits["turn"].params[n]
        assert p["identifiable"] and p["lo"] <= TRUTH[n] <= p["hi"], (n, p)
        assert abs(p["value"] - TRUTH[n]) / TRUTH[n] < TARGET[n] / 4, (n, p)
    k_turn, k_new = (fits[f].params["base.stiffness"] for f in ("turn", "newest"))
    assert k_new["hi"] - k_new["lo"] > 5 * (k_turn["hi"] - k_turn["lo"]), (k_new, k_turn)
