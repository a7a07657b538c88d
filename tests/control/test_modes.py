"""Roles, legal combinations and presets (SPEC §4.4)."""

from __future__ import annotations

import pytest

from server.control.modes import PRESET_HELP, PRESETS, PRESETS_3, ArmMode, check_modes, preset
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
SPEC_PRESETS_3 = ["redundant-free", "redundant-reactionless", "redundant-vs", "redundant-dual"]


def test_every_spec_preset_exists_is_legal_and_documented():
    assert list(PRESETS) == SPEC_PRESETS + SPEC_PRESETS_3
    assert set(PRESET_HELP) == set(PRESETS)
    for name in SPEC_PRESETS:
        assert make_config(name).links_u == 2
    for name in SPEC_PRESETS_3:
        cfg = make_config(name, ["sim.model_path=server/plant/trep-redundant.xml"])
        assert cfg.links_u == 3 and cfg.upper == PRESETS_3[name]["upper"]


def test_a_preset_of_the_other_model_is_refused_naming_this_models_presets():
    with pytest.raises(ConfigError, match="redundant-free, redundant-reactionless"):
        preset("sc", 3)
    with pytest.raises(ConfigError, match=r"3-link upper arm.*sc, sc-nolatch"):
        preset("redundant-vs", 2)
    with pytest.raises(ConfigError, match="is for a 2-link upper arm"):
        make_config("vs-lower", ["sim.model_path=server/plant/trep-redundant.xml"])


@pytest.mark.parametrize(
    ("upper", "lower", "message"),
    [
        (ArmMode(role="teleop", ik="sc"), ArmMode(), "works on a 2x2 Jacobian"),
        (ArmMode(role="teleop", ik="sc-e", rns=True), ArmMode(), "reactionless by itself"),
        (ArmMode(role="teleop", ik="sc-e"), ArmMode(role="mirror"), "upper arm like itself"),
        (ArmMode(role="teleop", ik="sc-e"), ArmMode(role="teleop", ik="sc-e"), "needs a 3-link"),
    ],
)
def test_combinations_a_3_link_arm_cannot_take_are_refused(upper, lower, message):
    with pytest.raises(ConfigError, match=message):
        check_modes(upper, lower, 3)
    with pytest.raises(ConfigError, match="needs a 3-link arm"):
        check_modes(ArmMode(role="teleop", ik="pinv"), ArmMode(), 2)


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
