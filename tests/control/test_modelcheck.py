"""A model file the controllers cannot drive is refused at start, naming what is wrong."""

from __future__ import annotations

import subprocess
import sys

import pytest

from server.console.settings import Settings
from server.control.modelcheck import check_model
from server.errors import PlantError
from server.plant.sim import DEFAULT_MODEL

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


@pytest.mark.parametrize(
    ("old", "new", "named"),
    [
        ('<joint name="x_b"', '<joint name="x_b" stifness="1"', "stifness"),  # typo'd attribute
        ("</worldbody>", "</worldbodyy>", "worldbody"),  # not well-formed XML
        ('mass="0.285"', 'mass="abc"', "mass"),
        ('<joint name="q_u2"', '<joint name="q_u9"', "servo_u2"),
        (
            '<body name="u_link2" pos="0.1 0 0">',
            '<body name="u_link2" pos="0.12 0 0">',
            "link lengths",
        ),
        ('mass="0.095"', 'mass="0.2"', "masses"),  # the upper tip payload
        ('stiffness="293"', 'stiffness="0"', "x_b stiffness"),
    ],
    ids=["typo", "not-xml", "bad-number", "joint-name", "link-length", "mass", "no-spring"],
)
def test_a_bad_model_is_refused_naming_what_is_wrong(tmp_path, old, new, named):
    path = _edited(tmp_path, old, new)
    with pytest.raises(PlantError) as err:
        check_model(path)
    assert named in str(err.value) and str(path) in str(err.value)


def test_a_lower_arm_edit_is_named_as_the_lower_arm(tmp_path):
    path = _edited(
        tmp_path, '<body name="l_link2" pos="0.1 0 0">', '<body name="l_link2" pos="0.09 0 0">'
    )
    with pytest.raises(PlantError, match="lower arm's tip site 'l_tip'"):
        check_model(path)


def test_settings_refuse_a_bad_model_for_the_sim_plant(tmp_path):
    with pytest.raises(ValueError, match=r"model file .* does not exist"):
        Settings(model=tmp_path / "missing.xml")


def test_serve_with_a_bad_model_fails_at_start_naming_the_field(tmp_path):
    path = _edited(tmp_path, 'mass="0.285"', 'mass="0.3"')
    proc = subprocess.run(
        [sys.executable, "-m", "server.cli", "serve", "--model", str(path), "--port", "8791"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2, proc.stderr
    assert "bad configuration" in proc.stderr and "model" in proc.stderr
    assert "masses or centres of mass disagree" in proc.stderr
    assert "console ready" not in proc.stderr  # nothing was started


def test_replay_with_a_bad_model_fails_naming_the_field(tmp_path):
    path = _edited(tmp_path, 'mass="0.285"', 'mass="0.3"')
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
    assert "masses or centres of mass disagree" in proc.stderr
    assert not (tmp_path / "out.csv").exists()
