"""Where the modes came from (#35): the preset last set, each setting changed since
with the preset's value and the new one, and the event log's sentence of a change."""

from __future__ import annotations

from server.console.modes_source import ModesSource
from server.control.config import ControlConfig
from server.control.modes import preset
from server.overrides import apply_overrides


def test_a_change_from_a_preset_is_named_with_old_and_new_and_undone_by_setting_it_back():
    sc = ControlConfig(**preset("sc"))
    src = ModesSource("sc")
    dz = apply_overrides(sc, ["input.deadzone=0.2"])
    assert (
        src.take(None, sc, dz) == f"modes: sc, modified: input.deadzone {sc.input.deadzone} → 0.2"
    )
    assert src.modified == {"input.deadzone": [sc.input.deadzone, 0.2]}
    both = apply_overrides(dz, ["input.deadzone=0.3", "input.speed=0.07"])
    src.take(None, dz, both)  # (the preset's value is kept as the first "before")
    assert src.modified == {"input.deadzone": [sc.input.deadzone, 0.3],
                            "input.speed": [sc.input.speed, 0.07]}  # fmt: skip
    back = apply_overrides(
        both, [f"input.deadzone={sc.input.deadzone}", f"input.speed={sc.input.speed}"]
    )
    src.take(None, both, back)
    assert src.modified == {} and src.based_on == "sc"


def test_a_preset_set_starts_afresh_and_a_replays_modes_are_from_nowhere():
    sc = ControlConfig(**preset("sc"))
    src = ModesSource("sc")
    src.take(None, sc, apply_overrides(sc, ["input.deadzone=0.2"]))
    arm = preset("dls")["upper"].model_dump()
    dls = apply_overrides(sc, [f"upper.{k}={v!r}".replace("'", '"') for k, v in arm.items()])
    assert src.take("dls", sc, dls) == "modes: preset dls"  # (its own arm modes unlisted)
    assert src.based_on == "dls" and src.modified == {}
    copy = src.copy()
    src.replaced()
    assert src.based_on is None and copy.based_on == "dls"  # (a copy to restore a refusal)
