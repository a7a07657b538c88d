"""A model file the controllers cannot drive is refused at start, naming what is wrong."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from server.console.settings import Settings
from server.control.controller import Controller
from server.control.model import AnalyticModel, ArmParams
from server.control.modelcheck import analytic_model, check_model
from server.control.tick import N_COLUMNS, run_ticks
from server.errors import PlantError
from server.plant.sim import DEFAULT_MODEL, SimPlant, load_model
from server.signals import LOG_COLUMNS
from server.tools.inputs import track_from_segments
from server.tools.replay import commands, make_config, ticks

SHIPPED = DEFAULT_MODEL.read_text()


def _edited(tmp_path, old: str, new: str, count: int = 1):
    assert old in SHIPPED, old
    path = tmp_path / "edited.xml"
    path.write_text(SHIPPED.replace(old, new, count))
    return path


def test_the_shipped_model_passes():
    check_model(DEFAULT_MODEL)


def test_an_edited_base_stiffness_is_allowed(tmp_path):
    # Researchers change the base; the controllers read K_b from nowhere but the plant.
    check_model(_edited(tmp_path, 'stiffness="293"', 'stiffness="500"'))


LONGER = ('<body name="u_link2" pos="0.1 0 0">', '<body name="u_link2" pos="0.13 0 0">')
HEAVIER = ('mass="0.095"', 'mass="0.25"')  # the upper tip payload


def test_edited_link_lengths_and_masses_are_adopted_from_the_file(tmp_path):
    """SPEC §2.6: the controllers' model is the file's, for 2 links as for 3."""
    longer = _edited(tmp_path, *LONGER)
    check_model(longer)
    am = analytic_model(load_model(longer))
    assert am.upper.lengths == pytest.approx((0.13, 0.1)) and am.lower.lengths == (0.1, 0.1)
    heavier = _edited(tmp_path, *HEAVIER)
    check_model(heavier)
    am = analytic_model(load_model(heavier))
    shipped = ArmParams()
    assert am.upper.moments[1] == pytest.approx(shipped.c2 + (0.25 - 0.095) * 0.1)
    assert am.upper.moments[0] == pytest.approx(shipped.c1 + (0.25 - 0.095) * 0.1)
    assert am.lower.moments == pytest.approx(shipped.chain.moments)
    assert am.plant.H_b == pytest.approx(2.37 + 0.25 - 0.095)


def _drive(path, preset: str, model: AnalyticModel | None = None):
    """Pushes the upper stick inward (−y) for 1.5 s; the rows and the plant."""
    cfg = make_config(preset, [f"sim.model_path={path}"])
    plant = SimPlant(cfg.sim)
    plant.configure()
    plant.activate()
    ctrl = Controller(cfg, plant.control_dt, model or analytic_model(plant.model))
    track = track_from_segments([(0.3, (0.0,) * 4, False), (1.5, (0.0, -0.8, 0.0, 0.0), True)])
    cmds, halts = commands(track, cfg)
    rows = np.zeros((ticks(track, plant.control_dt), N_COLUMNS))
    run_ticks(plant, ctrl, np.ascontiguousarray(track.t), cmds, halts, rows)
    return {c: rows[:, i] for i, c in enumerate(LOG_COLUMNS)}, plant


def test_a_heavier_payload_is_compensated_with_the_files_masses(tmp_path):
    """reactionless-single on a file whose upper payload is 0.25 kg: the lower arm
    cancels the upper arm's momentum with the file's H_bm.  Measured: 0.05 mm of base
    peak; the shipped arm's masses on the same file leave 0.49 mm."""
    path = _edited(tmp_path, *HEAVIER)
    own, _ = _drive(path, "reactionless-single")
    assert np.ptp(own["q_u2"]) > 0.5  # the arm really moved
    shipped = AnalyticModel(plant=analytic_model(load_model(path)).plant)
    other, _ = _drive(path, "reactionless-single", shipped)
    peak, peak_shipped = np.abs(own["x_b"]).max(), np.abs(other["x_b"]).max()
    assert peak < 1e-4 and peak < peak_shipped / 4, (peak, peak_shipped)


def test_the_tip_the_controllers_see_is_the_files_tip(tmp_path):
    """A longer upper link 1 (0.13 m): the tip in the rows (the controllers' kinematics)
    is where MuJoCo puts the tip site, at the start and after a drive."""
    rows, plant = _drive(_edited(tmp_path, *LONGER), "sc")
    assert rows["ee_u_y"][0] == pytest.approx(0.23, abs=1e-9)
    site = plant.data.site_xpos[plant.model.site("u_tip").id]
    base = plant.data.xpos[plant.model.body("base").id]
    assert np.ptp(rows["ee_u_y"]) > 0.05
    np.testing.assert_allclose([rows["ee_u_x"][-1], rows["ee_u_y"][-1]], site[:2] - base[:2],
                               atol=2e-4)  # fmt: skip


@pytest.mark.parametrize(
    ("old", "new", "named"),
    [
        ('<joint name="x_b"', '<joint name="x_b" stifness="1"', "stifness"),  # typo'd attribute
        ("</worldbody>", "</worldbodyy>", "worldbody"),  # not well-formed XML
        ('mass="0.285"', 'mass="abc"', "mass"),
        ('<joint name="q_u2"', '<joint name="q_u9"', "servo_u2"),
        (
            '<body name="u_link2" pos="0.1 0 0">',
            '<body name="u_link2" pos="0.1 0.02 0">',
            "a link or the tip site is off its link's axis",
        ),
        (
            '<inertial pos="0.05 0 0" mass="0.025"',
            '<inertial pos="0.05 0.02 0" mass="0.025"',
            "a centre of mass is off its link's axis",
        ),
        (
            '<body name="u_link2" pos="0.1 0 0">',
            '<body name="u_link2" pos="-0.1 0 0">',
            "link lengths must be > 0",
        ),
        ('stiffness="293"', 'stiffness="0"', "x_b stiffness"),
    ],
    ids=["typo", "not-xml", "bad-number", "joint-name", "off-axis-link", "off-axis-mass",
         "negative-length", "no-spring"],
)  # fmt: skip
def test_a_bad_model_is_refused_naming_what_is_wrong(tmp_path, old, new, named):
    path = _edited(tmp_path, old, new)
    with pytest.raises(PlantError) as err:
        check_model(path)
    assert named in str(err.value) and str(path) in str(err.value)


def test_a_lower_arm_edit_is_named_as_the_lower_arm(tmp_path):
    path = _edited(
        tmp_path, '<body name="l_link2" pos="0.1 0 0">', '<body name="l_link2" pos="0.1 0 0.01">'
    )
    check_model(path)  # (off the plane, along the joint axis: still a planar chain)
    path = _edited(
        tmp_path, '<body name="l_link2" pos="0.1 0 0">', '<body name="l_link2" pos="0.1 0.01 0">'
    )
    with pytest.raises(PlantError, match="lower arm's tip site 'l_tip'"):
        check_model(path)


def test_settings_refuse_a_bad_model_for_the_sim_plant(tmp_path):
    with pytest.raises(ValueError, match=r"model file .* does not exist"):
        Settings(model=tmp_path / "missing.xml")


def test_serve_with_a_bad_model_fails_at_start_naming_the_field(tmp_path):
    path = _edited(
        tmp_path,
        '<inertial pos="0.05 0 0" mass="0.025"',
        '<inertial pos="0.05 0.02 0" mass="0.025"',
    )
    proc = subprocess.run(
        [sys.executable, "-m", "server.cli", "serve", "--model", str(path), "--port", "8791"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2, proc.stderr
    assert "bad configuration" in proc.stderr and "model" in proc.stderr
    assert "a centre of mass is off its link's axis" in proc.stderr
    assert "console ready" not in proc.stderr  # nothing was started


def test_replay_with_a_bad_model_fails_naming_the_field(tmp_path):
    path = _edited(
        tmp_path,
        '<inertial pos="0.05 0 0" mass="0.025"',
        '<inertial pos="0.05 0.02 0" mass="0.025"',
    )
    inp = tmp_path / "in.csv"
    inp.write_text(
        "t,"
        + ",".join([f"ax{i}" for i in range(4)] + [f"b{i}" for i in range(17)])
        + "\n"
        + ",".join(["0"] * 22)
        + "\n"
    )
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "server.cli",
            "replay",
            str(inp),
            "--preset",
            "sc",
            "--set",
            f"sim.model_path={path}",
            "--out",
            str(tmp_path / "out.csv"),
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2, proc.stderr
    assert "a centre of mass is off its link's axis" in proc.stderr
    assert not (tmp_path / "out.csv").exists()


def test_the_console_drives_and_draws_the_edited_arm(tmp_path):
    """End to end: the live loop's tip is the file's (0.23 m stretched), and the page is
    told the file's link lengths (the 2D view draws with them) and det J's scale."""
    import time

    from fastapi.testclient import TestClient

    from tests.serve_util import console_app

    path = _edited(tmp_path, *LONGER)
    with TestClient(console_app(tmp_path / "recordings", model=path)) as client:
        with client.websocket_connect("/ws") as ws:
            hello = ws.receive_json()
        assert hello["link_lengths"] == {"u": [pytest.approx(0.13), 0.1], "l": [0.1, 0.1]}
        assert hello["det_max"] == pytest.approx(0.013)
        t_end = time.monotonic() + 10.0
        while (s := client.get("/api/state").json()).get("ee_u_y") is None:
            assert time.monotonic() < t_end, "no state"
            time.sleep(0.05)
        assert s["ee_u_y"] == pytest.approx(0.23, abs=1e-4)
