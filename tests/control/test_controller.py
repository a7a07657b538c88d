"""The controllers' parameters and state cross into compiled code as flat arrays:
the flat forms round-trip exactly, for every preset, and a mode change keeps only
the command and the e-stop."""

from __future__ import annotations

import numpy as np
import pytest

from server.control.config import (
    INITIAL,
    N_PARAMS,
    N_STATE,
    ControlConfig,
    Params,
    State,
    flatten,
    params_from,
    state_from,
    state_into,
)
from server.control.controller import Controller
from server.control.gamepad import OperatorCommand
from server.control.model import AnalyticModel, ArmParams, redundant_chain
from server.control.modes import IKS, PRESETS, PRESETS_3, ROLES, VS_LAYERS, ArmMode, ArmModeParams
from server.control.observer import ObserverState
from server.control.sc import SCConfig, SCState
from server.control.vibration import VSState
from server.jit.codec import flat, layout, offset, unflat_py


@pytest.mark.parametrize("preset", list(PRESETS))
def test_the_flat_parameters_round_trip_exactly(preset):
    three = preset in PRESETS_3
    cfg = ControlConfig(**PRESETS[preset], links_u=3 if three else 2)
    p = flatten(cfg, 0.001, AnalyticModel(upper=redundant_chain() if three else ArmParams().chain))
    a = flat(p)
    assert a.shape == (N_PARAMS,)
    assert params_from(a) == p
    assert ROLES[params_from(a).upper.role] == cfg.upper.role
    assert ROLES[params_from(a).lower.role] == cfg.lower.role


def test_the_flat_state_round_trips_exactly():
    s = State(SCState(-1, True), SCState(1, False), VSState(0.25, 0.1, -0.2),
              VSState(-1.0, 0.0, 0.0), ObserverState(1e-4, -3e-3, 2e-2, False), True,
              (0.03, 0.21), (0.5, -0.25, 2.5, 1e-17, -3.0), True, True, 0.75, 0.125,
              0.25, True)  # fmt: skip
    a = flat(s)
    assert a.shape == (N_STATE,) and state_from(a) == s
    b = np.zeros(N_STATE)
    state_into(s, b)
    np.testing.assert_array_equal(a, b)
    assert state_from(flat(INITIAL)) == INITIAL


def test_the_mode_codes_follow_the_mode_names():
    assert (ROLES, IKS, VS_LAYERS) == (
        ("teleop", "hold", "mirror", "compensate", "suppress"),
        ("sc", "dls", "jinv", "sc-e", "pinv"),
        ("off", "released", "always"),
    )
    assert tuple(ArmMode.model_fields) == ArmModeParams._fields


def test_the_flat_layout_is_the_declaration():
    """Each config field is one number of the flat form, where the declaration puts it:
    a field added to a config moves everything after it, with no index to renumber."""
    names = [path for path, _ in layout(Params)]
    sc = offset(Params, "sc")
    assert names[sc : sc + len(SCConfig.model_fields)] == [f"sc.{f}" for f in SCConfig.model_fields]
    assert len(names) == N_PARAMS == len(set(names))
    cfg = ControlConfig(**PRESETS["vs-upper"], sc=SCConfig(b_mode="tracking", b0=42.0))
    a = flat(flatten(cfg, 0.001, AnalyticModel()))
    assert a[offset(Params, "sc.b0")] == 42.0
    assert a[offset(Params, "sc.b_mode")] == 1.0  # "tracking": its index in the Literal
    assert unflat_py(a, Params) == params_from(a)  # Python's codec is the compiled one


def test_a_mode_change_keeps_the_command_and_the_estop_only():
    c = Controller(ControlConfig(**PRESETS["sc"]), 0.001)
    push = OperatorCommand((0.0, 0.05), (0.0, 0.0), True, False)
    for _ in range(50):
        out = c.step((1.2, 0.6, 1.5, 0.1), (0.0, 0.0, 0.0, 0.0), 1e-4, push)
    c.request_estop()
    before = c.state
    c.reconfigure(ControlConfig(**PRESETS["dls"]))
    after = c.state
    assert after.prev == before.prev == out.dq and after.estop
    assert after._replace(prev=INITIAL.prev, estop=False) == INITIAL
    assert c.params.upper.ik == IKS.index("dls")
