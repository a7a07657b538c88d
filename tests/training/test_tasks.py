"""Task files (SPEC §13): the shipped ones cover every kind and both models; a bad file
is refused naming the file and the field, at load and when `trep serve` starts."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from server.tools.launch import free_port
from server.training.tasks import KINDS, SHIPPED, TaskError, load_task, load_tasks

GOOD = """
name = "mine"
kind = "reach"
description = "one target"
preset = "sc"
time_limit_s = 30
[[targets]]
x = 0.05
y = 0.15
"""


def _write(tmp_path: Path, text: str, name: str = "t.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_the_shipped_tasks_cover_every_kind_and_the_redundant_model():
    tasks = load_tasks()
    assert {t.kind for t in tasks.values()} == set(KINDS)
    assert any(t.model == "redundant" for t in tasks.values())
    assert any(t.link_delay_s >= 6.0 for t in tasks.values())  # one from the ground (§12)
    for t in tasks.values():
        assert t.config().links_u == t.links_u  # its preset and settings are valid
        assert t.summary()["time_limit_s"] == t.time_limit_s


def test_an_instructors_folder_adds_its_tasks(tmp_path):
    _write(tmp_path, GOOD)
    tasks = load_tasks(tmp_path)
    assert "mine" in tasks and len(tasks) == len(load_tasks()) + 1


@pytest.mark.parametrize(("text", "field"), [
    (GOOD + "\nspeed = 3\n", "speed"),  # an unknown field
    (GOOD.replace('kind = "reach"', 'kind = "race"'), "kind"),
    (GOOD.replace("time_limit_s = 30", "time_limit_s = -1"), "time_limit_s"),
    (GOOD.replace("time_limit_s = 30", 'time_limit_s = "30"'), "time_limit_s"),
    (GOOD.replace('preset = "sc"', 'preset = "redundant-vs"'), "preset"),
    (GOOD.replace("x = 0.05", "x = 0.25"), "targets[0]"),  # out of the arm's reach
    (GOOD.replace("y = 0.15", "y = nan"), "targets.0.y"),
    (GOOD.replace('name = "mine"', 'name = "Mine Task"'), "name"),
    (GOOD.split("[[targets]]")[0], "targets"),  # a reach task with no target
    (GOOD.replace('kind = "reach"', 'kind = "damp"'), "base_bound_m"),
    (GOOD.replace('kind = "reach"', 'kind = "singularity"'), "passes"),
    (GOOD.replace('kind = "reach"', 'kind = "dual"'), "targets"),
    (GOOD + "link_delay_s = 11\n", "link_delay_s"),  # over SPEC §12's round trips
    (GOOD.replace("description = \"one target\"", "description = \"a\\u0007b\""), "description"),
])  # fmt: skip
def test_a_bad_task_file_is_refused_naming_the_file_and_the_field(tmp_path, text, field):
    path = _write(tmp_path, text)
    with pytest.raises(TaskError) as err:
        load_task(path)
    msg = str(err.value)
    assert str(path) in msg and field in msg, msg


def test_not_toml_and_a_name_used_twice_are_refused(tmp_path):
    with pytest.raises(TaskError, match=r"t\.toml: not TOML"):
        load_task(_write(tmp_path, "name = "))
    (tmp_path / "t.toml").unlink()
    shipped = (SHIPPED / "reach-basics.toml").read_text()
    _write(tmp_path, shipped, "again.toml")
    with pytest.raises(TaskError, match=r"again\.toml: name: 'reach-basics' is also"):
        load_tasks(tmp_path)
    with pytest.raises(TaskError, match="not a folder"):
        load_tasks(tmp_path / "missing")


def test_serve_with_a_bad_task_folder_exits_2_naming_the_file_and_field(tmp_path):
    _write(tmp_path, GOOD.replace("time_limit_s = 30", "time_limit_s = 0"), "bad.toml")
    out = subprocess.run(
        [sys.executable, "-m", "server.cli", "serve", "--tasks", str(tmp_path),
         "--recordings", str(tmp_path / "rec"), "--port", str(free_port())],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert out.returncode == 2, out.stderr[-2000:]
    assert "bad.toml" in out.stderr and "time_limit_s" in out.stderr, out.stderr[-2000:]
