"""Roles, legal combinations and presets (SPEC §4.4)."""

from __future__ import annotations

import pytest

from server.control.modes import PRESET_HELP, PRESETS, ArmMode, check_modes
from server.errors import ConfigError
from server.tools.replay import make_config

SPEC_PRESETS = [
    "sc",
    "sc-nolatch",
    "dls",
    "jinv",
    "reactionless-single",
    "reactionless-dual",
    "symmetric",
    "vs-upper",
    "vs-lower",
]


def test_every_spec_preset_exists_is_legal_and_documented():
    assert list(PRESETS) == SPEC_PRESETS
    assert set(PRESET_HELP) == set(PRESETS)
    for name in PRESETS:
        make_config(name)


@pytest.mark.parametrize(
    ("upper", "lower", "message"),
    [
        (ArmMode(role="mirror"), ArmMode(), "only the lower arm"),
        (ArmMode(role="hold"), ArmMode(role="compensate"), "needs a moving upper arm"),
        (ArmMode(role="suppress"), ArmMode(role="suppress"), "only one arm may suppress"),
        (ArmMode(role="teleop", vs="released"), ArmMode(role="suppress"), "only one arm"),
        (ArmMode(role="teleop", vs="always"), ArmMode(role="compensate"), "would cancel"),
        (ArmMode(role="suppress"), ArmMode(role="mirror"), "would cancel"),
        (ArmMode(role="hold", rns=True), ArmMode(), "apply only to a teleop arm"),
        (ArmMode(role="teleop", rns=True, vs="always"), ArmMode(), "choose one"),
    ],
)
def test_illegal_combinations_are_refused_with_the_reason(upper, lower, message):
    with pytest.raises(ConfigError, match=message):
        check_modes(upper, lower)


def test_illegal_combination_through_set_is_a_clear_config_error():
    with pytest.raises(ConfigError, match="only the lower arm"):
        make_config("sc", ['upper.role="mirror"'])
    with pytest.raises(ConfigError, match="only one arm may suppress"):
        make_config("vs-lower", ['upper.vs="released"'])
