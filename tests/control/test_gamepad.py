"""Operator input mapping (SPEC §5)."""

from __future__ import annotations

import math

import pytest
from pydantic import ValidationError

from server.control.gamepad import InputConfig, map_input, stick

CFG = InputConfig()


def _buttons(**pressed: float) -> list[float]:
    b = [0.0] * 17
    for k, v in pressed.items():
        b[int(k[1:])] = v
    return b


def test_deadman_must_be_held_for_any_motion():
    axes = [0.5, -0.5, 0.3, 0.3]
    off = map_input(CFG, axes, _buttons())
    assert off.u == (0.0, 0.0) and off.l == (0.0, 0.0) and not off.deadman
    on = map_input(CFG, axes, _buttons(b4=1.0))
    assert on.deadman and on.u != (0.0, 0.0) and on.l != (0.0, 0.0)


def test_stick_up_is_plus_y_and_right_is_plus_x():
    vx, vy = map_input(CFG, [0.0, -1.0, 0.0, 0.0], _buttons(b4=1.0)).u
    assert vx == 0.0 and vy == pytest.approx(CFG.speed)
    vx, vy = map_input(CFG, [1.0, 0.0, 0.0, 0.0], _buttons(b4=1.0)).u
    assert vx == pytest.approx(CFG.speed) and vy == 0.0


def test_radial_deadzone_rescaled_so_full_deflection_stays_full_speed():
    assert stick(CFG, 0.05, 0.05) == (0.0, 0.0)  # |(.05,.05)| = .071 < .08
    vx, vy = stick(CFG, 0.0, -(0.08 + 0.92 / 2))
    assert vy == pytest.approx(CFG.speed / 2)
    vx, vy = stick(CFG, 1 / math.sqrt(2), -1 / math.sqrt(2))
    assert math.hypot(vx, vy) == pytest.approx(CFG.speed)
    assert vx == pytest.approx(vy)  # direction kept
    # a square-gate pad reports |(1, 1)| > 1: capped at full speed
    assert math.hypot(*stick(CFG, 1.0, 1.0)) == pytest.approx(CFG.speed)


def test_estop_button_wins_over_deadman():
    cmd = map_input(CFG, [1.0, 0.0, 0.0, 0.0], _buttons(b4=1.0, b1=1.0))
    assert cmd.estop and cmd.u == (0.0, 0.0)


def test_mapping_is_configurable():
    cfg = InputConfig(upper_axes=(2, 3), deadman_button=5, speed=0.05, invert_y=False)
    cmd = map_input(cfg, [1.0, 0.0, 0.0, 1.0], _buttons(b5=1.0))
    assert cmd.u == (0.0, pytest.approx(0.05))


@pytest.mark.parametrize(
    "kw",
    [
        {"deadzone": 1.5},
        {"speed": -1.0},
        {"speed": float("nan")},
        {"deadman_button": 17},
        {"upper_axes": (0, 4)},
        {"deadman_button": 1},
    ],
)
def test_bad_input_configuration_is_refused(kw):
    with pytest.raises(ValidationError):
        InputConfig(**kw)
