"""The testbed is not its model (SPEC §14): a plant that runs a truth while the
controllers believe the shipped model, and a box whose sensing differs from the host's
calibration."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from server.errors import PlantError
from server.jit.codec import unflat_py
from server.plant.calibration import (
    TESTBED_LIKE_CALIBRATION,
    HwCal,
    load_calibration,
    resolve_calibration,
)
from server.plant.hardware_kernel import dac_code
from server.plant.sim import (
    DEFAULT_MODEL,
    REDUNDANT_MODEL,
    TESTBED_LIKE,
    SimConfig,
    SimPlant,
    check_truth,
    resolve_plant_model,
)


def test_the_testbed_like_truth_differs_as_documented_and_weighs_the_same():
    a = mujoco.MjModel.from_xml_path(str(DEFAULT_MODEL))
    b = mujoco.MjModel.from_xml_path(str(TESTBED_LIKE))
    check_truth(DEFAULT_MODEL, TESTBED_LIKE)  # the same robot
    assert b.jnt_stiffness[0] / a.jnt_stiffness[0] == pytest.approx(310 / 293)
    assert b.dof_damping[0] / a.dof_damping[0] == pytest.approx(2.60 / 2.12)
    assert np.all(b.dof_frictionloss[1:] > 0) and np.all(a.dof_frictionloss == 0)
    assert not np.allclose(a.actuator_gainprm[:, 0], b.actuator_gainprm[:, 0])
    assert b.body("base").mass[0] == a.body("base").mass[0]  # as weighed
    assert b.body("u_tip_payload").mass[0] != a.body("u_tip_payload").mass[0]


def test_the_sim_plant_runs_its_truth():
    plant = SimPlant(SimConfig(plant_model=TESTBED_LIKE))
    assert plant.model.jnt_stiffness[0] == 310.0
    assert SimPlant(SimConfig()).model.jnt_stiffness[0] == 293.0


def test_a_truth_that_is_another_robot_is_refused():
    with pytest.raises(PlantError, match="is not the robot of"):
        check_truth(DEFAULT_MODEL, REDUNDANT_MODEL)
    with pytest.raises(PlantError, match="neither a shipped model"):
        resolve_plant_model("nowhere.xml")


def test_the_replayed_controllers_believe_the_model_not_the_plant():
    """A replay on the truth differs from one on the belief, and the controllers'
    model in it is the belief's (its H_b), not the truth's."""
    from server.control.modelcheck import analytic_model
    from server.plant.sim import load_model
    from server.tools import replay

    seen = []
    real = replay.Controller

    class Spy(real):  # type: ignore[misc, valid-type]
        def __init__(self, cfg, dt, model):
            seen.append(model)
            super().__init__(cfg, dt, model)

    replay.Controller = Spy
    try:
        from dataclasses import replace

        from server.identify.excitation import excitation

        full = excitation(60.0)
        keep = full.t < 6.0  # still, then the upper arm out of its singular home
        track = replace(full, t=full.t[keep], axes=full.axes[keep], buttons=full.buttons[keep])
        on_truth = replay.run_replay(
            track, replay.make_config("sc", [f"sim.plant_model={TESTBED_LIKE}"])
        )
        on_belief = replay.run_replay(track, replay.make_config("sc", []))
    finally:
        replay.Controller = real
    belief = analytic_model(load_model(DEFAULT_MODEL))
    assert seen[0] == belief and seen[1] == belief
    assert not np.allclose(on_truth[:, 1], on_belief[:, 1])  # x_b: the truth rings otherwise


def test_the_boxs_true_sensing_differs_from_the_hosts_belief():
    host = load_calibration()
    box = load_calibration(resolve_calibration("testbed-like"))
    assert resolve_calibration("testbed-like") == TESTBED_LIKE_CALIBRATION
    # the gauge: gain +3 %, zero 20 mV, drifting 3 mV a minute
    code0, code1 = box.adc_code(0.001, 0.0), box.adc_code(0.001, 600.0)
    assert code1 > code0  # ten minutes of drift: 30 mV, ~12 codes
    assert box.adc_code(0.001) != host.adc_code(0.001)
    # the D/A: the host's code for 1 rad/s, through the box's true gain per joint
    code = int(dac_code(unflat_py(host.flat(), HwCal), 1.0, 0))
    assert box.velocity(code, 0) == pytest.approx(1.03, rel=1e-3)
    assert box.velocity(code, 2) == pytest.approx(0.97, rel=1e-3)


def test_a_host_that_knows_the_dac_gain_divides_it_out():
    box = load_calibration(resolve_calibration("testbed-like"))
    host = box.model_copy(update={"dac": box.dac.model_copy(update={"offset_volts": (0.0,) * 4})})
    c = unflat_py(host.flat(), HwCal)
    for j in range(4):
        assert box.velocity(int(dac_code(c, 1.0, j)), j) == pytest.approx(1.0, abs=2e-3)
