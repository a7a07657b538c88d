"""The fit watched live (SPEC §14): silent on a matched model, raised on the
testbed-like truth, with the sentence that says which signal and by how much."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from server.identify.excitation import PRESET, SETTINGS, excitation
from server.identify.watch import FACTOR, FitWatch
from server.plant.sim import DEFAULT_MODEL, TESTBED_LIKE
from server.tools.replay import make_config, run_replay


@pytest.fixture(scope="module")
def track():
    full = excitation(60.0)
    keep = full.t < 25.0  # the upper arm's sweeps and steps
    return replace(full, t=full.t[keep], axes=full.axes[keep], buttons=full.buttons[keep])


def _watch(track, truth) -> tuple[FitWatch, list[tuple[bool, str]]]:
    sets = [*SETTINGS, *([f"sim.plant_model={truth}"] if truth else [])]
    rows = run_replay(track, make_config(PRESET, sets))
    said: list[tuple[bool, str]] = []
    w = FitWatch(DEFAULT_MODEL, 0.001, lambda raised, text: said.append((raised, text)))
    for k in range(0, len(rows), 37):  # in the recorder's uneven blocks
        w.feed("rec", rows[k : k + 37])
    return w, said


def test_a_matched_model_never_raises_it(track):
    w, said = _watch(track, None)
    assert said == [] and not w.raised
    r = w.status()["residual"]
    assert w.windows == pytest.approx(len(track.t) / 10, abs=2)
    # what is left is the sensors' own noise: well under the threshold
    assert r["x_b"] < 1e-5 and max(r[f"q_{j}"] for j in ("u1", "u2", "l1", "l2")) < 1e-5


def test_the_testbed_like_truth_raises_it_with_its_reason(track):
    w, said = _watch(track, TESTBED_LIKE)
    assert said and said[0][0] is True
    text = said[0][1]
    assert text.startswith("the model no longer fits the robot: ") and text.endswith("calibrate")
    ratio = float(text.split(", ")[1].split(" ×")[0])
    assert ratio > FACTOR
    st = w.status()
    assert set(st["threshold"]) == {"x_b", "q_u1", "q_u2", "q_l1", "q_l2"}
    assert st["threshold"]["x_b"] == pytest.approx(3e-5)


def test_a_reset_forgets_what_was_held(track):
    w, _ = _watch(track, TESTBED_LIKE)
    w.reset()
    assert w.residual() is None
    assert np.isfinite(w.windows)


def test_through_an_io_box_each_command_is_held_against_the_step_it_drove(track):
    """The I/O box applies a command one tick after the state it answered: on rows where
    each command drove the next row's step, a watch that knows the lag leaves what the
    sim's own rows leave (the sensors' noise); held as the sim's, the moving joints
    show the lag (the window's free responses take most of it: it stays silent)."""
    from server.signals import JOINTS, ROW_COLUMNS

    rows = run_replay(track, make_config(PRESET, list(SETTINGS)))
    cmd = [ROW_COLUMNS.index(f"dq_cmd_{j}") for j in JOINTS]
    late = rows.copy()
    late[:-1, cmd] = rows[1:, cmd]  # (the row's command drove the step after it)

    def residual(data, lag: int) -> dict[str, float]:
        w = FitWatch(DEFAULT_MODEL, 0.001, lag=lag)
        for k in range(0, len(data), 37):
            w.feed("rec", data[k : k + 37])
        assert not w.raised
        return w.status()["residual"]

    own, known, unknown = residual(rows, 0), residual(late, 1), residual(late, 0)
    for s in own:
        assert known[s] == pytest.approx(own[s], rel=0.02), s
    assert unknown["q_u2"] > 1.5 * own["q_u2"], (unknown, own)


def test_on_the_redundant_arm_it_watches_u3_too_silent_matched_raised_on_a_truth(track, tmp_path):
    """The 3-link upper arm (SPEC §2.6): its five joints held, silent on the matched
    model, raised where the drives have friction the model does not know."""
    import mujoco

    from server.plant.sim import resolve_model

    model = resolve_model("redundant")
    spec = mujoco.MjSpec.from_file(str(model))
    for j in ("u1", "u2", "u3", "l1", "l2"):
        spec.joint(f"q_{j}").frictionloss = 0.03 if j.endswith("1") else 0.008
    truth = tmp_path / "friction.xml"
    truth.write_text(spec.to_xml())
    said = {}
    for name, plant in (("matched", None), ("friction", truth)):
        sets = [f"sim.model_path={model}", "lower.role=teleop"]
        sets += [f"sim.plant_model={plant}"] if plant else []
        rows = run_replay(track, make_config("redundant-free", sets))
        w = FitWatch(model, 0.001)
        for k in range(0, len(rows), 37):
            w.feed("rec", rows[k : k + 37])
        said[name] = w
    assert said["matched"].joints == ("u1", "u2", "u3", "l1", "l2")
    r = said["matched"].status()["residual"]
    assert not said["matched"].raised and max(r.values()) < 1e-5, r
    assert said["friction"].raised


def test_the_watchs_gauge_filter_is_the_first_order_filter_scipy_computes():
    from scipy.signal import lfilter

    from server.identify.watch import _low_pass

    x = np.random.default_rng(3).normal(size=200)
    for a, y0 in ((0.13, 0.7), (1.0, -2.0), (0.02, 0.0)):
        want, _ = lfilter([a], [1.0, a - 1.0], x, zi=[(1.0 - a) * y0])
        assert _low_pass(x, a, y0) == pytest.approx(want, rel=1e-12, abs=1e-15)


def test_the_console_starts_without_scipy():
    """SPEC §9's start-up: scipy's import alone took seconds on this machine; only the
    tools that fit or test (identification, the bench) need it."""
    import subprocess
    import sys

    code = "import sys, server.console.app; print([m for m in sys.modules if 'scipy' in m])"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout[:300]


def test_readings_held_through_a_lossy_link_do_not_raise_it(track):
    """Through the I/O box a lost status is ridden through by holding the last reading
    (plant/hardware.py; the row's io_cmd_lag is then NaN).  On a matched model with 10 %
    of the readings held, a watch that took them as read raised "no longer fits" (q_u2
    5.7 x an encoder count: a window started from a held reading starts a tick behind);
    leaving them out it stays at what the fresh readings leave."""
    from server.recording.store import I_CMD_LAG
    from server.signals import JOINTS, ROW_COLUMNS

    rows = run_replay(track, make_config(PRESET, list(SETTINGS)))
    col = {c: i for i, c in enumerate(ROW_COLUMNS)}
    cmd = [col[f"dq_cmd_{j}"] for j in JOINTS]
    boxed = np.full((len(rows), I_CMD_LAG + 1), 1.0)  # (a recording's row: 1 in flight)
    boxed[:, : rows.shape[1]] = rows
    boxed[:-1, cmd] = rows[1:, cmd]  # (the row's command drove the step after it)
    sensed = [col["defl_meas"], *(col[f"q_{j}"] for j in ("u1", "u2", "l1", "l2"))]
    lost = np.flatnonzero(np.random.default_rng(1).random(len(rows)) < 0.10)
    held = boxed.copy()
    for k in lost[lost > 0]:
        held[k, sensed] = held[k - 1, sensed]
        held[k, I_CMD_LAG] = np.nan

    def watched(data):
        said: list[tuple[bool, str]] = []
        w = FitWatch(DEFAULT_MODEL, 0.001, lambda raised, text: said.append((raised, text)), 1)
        for k in range(0, len(data), 37):
            w.feed("rec", data[k : k + 37])
        return said, w.status()["residual"]

    said, r = watched(held)
    assert said == [], said
    _, clean = watched(boxed)
    for s in clean:
        assert r[s] == pytest.approx(clean[s], rel=0.25), (s, r, clean)
    # (the same rows with the held ones unmarked: what the watch did before)
    blind = held.copy()
    blind[:, I_CMD_LAG] = 1.0
    said, _ = watched(blind)
    assert said and said[0][0] is True, said
