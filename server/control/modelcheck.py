"""The analytic model held against a model file (SPEC §2.5): the controllers drive
with `model.py`, so a file whose arms disagree with it would be driven wrongly.
Checked at start by `trep serve` and `trep replay`; also what the tests hold."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np

from server.control.model import ArmParams, PlantParams, fk, h_bm
from server.errors import PlantError
from server.plant.sim import SITE_NAMES, SimConfig, SimPlant, load_model


def plant_params_from_model(model: mujoco.MjModel) -> PlantParams:
    """K_b, D_b and the total translating mass as the model file has them."""
    jid = model.joint("x_b").id
    return PlantParams(
        arm=ArmParams(),
        H_b=float(model.body_subtreemass[model.body("base").id]),
        K_b=float(model.jnt_stiffness[jid]),
        D_b=float(model.dof_damping[model.jnt_dofadr[jid]]),
    )


# Poses at which a model file must agree with the controllers' analytic model.
CHECK_POSES = ((np.pi / 2, 0.0), (0.3, 1.2), (2.0, -0.8), (-1.0, 2.5))


def check_model(path: Path) -> None:
    """Load a model file and check it is a TREP the controllers can drive.

    The controllers use the analytic model (link lengths, masses), so an edited
    file whose arms disagree with it would be driven wrongly: refuse it, naming
    the quantity that disagrees.  Raises PlantError.
    """
    if not path.is_file():
        raise PlantError(f"model file {path} does not exist")
    model = load_model(path)
    plant = SimPlant(SimConfig(model_path=path), model)
    try:
        plant.configure()
    except PlantError as exc:
        raise PlantError(f"model file {path}: {exc}") from None
    jid = model.joint("x_b").id
    for name, value in (
        ("joint x_b stiffness", model.jnt_stiffness[jid]),
        ("base subtree mass", model.body_subtreemass[model.body("base").id]),
    ):
        if not value > 0:
            raise PlantError(f"model file {path}: {name} must be > 0, got {value:g}")
    arm = ArmParams()
    data = mujoco.MjData(model)
    mass = np.zeros((model.nv, model.nv))
    base = model.body("base").id
    for pose in CHECK_POSES:
        data.qpos[:] = 0.0
        data.qpos[1:5] = (*pose, *pose)
        mujoco.mj_forward(model, data)
        mujoco.mj_fullM(model, data, mass)
        for k, (tag, site) in enumerate(zip(("upper", "lower"), SITE_NAMES, strict=True)):
            tip = data.site_xpos[model.site(site).id][:2] - data.xpos[base][:2]
            want = fk(arm, pose)
            if not np.allclose(tip, want, atol=1e-6):
                raise PlantError(
                    f"model file {path}: the {tag} arm's tip site '{site}' is at "
                    f"({tip[0]:.4f}, {tip[1]:.4f}) m at q={pose}, but the controllers' "
                    f"kinematics (l1={arm.l1}, l2={arm.l2} m) put it at "
                    f"({want[0]:.4f}, {want[1]:.4f}); the link lengths disagree"
                )
            got = mass[0, 1 + 2 * k : 3 + 2 * k]
            want = h_bm(arm, pose)
            if not np.allclose(got, want, rtol=1e-4, atol=1e-7):
                raise PlantError(
                    f"model file {path}: the {tag} arm's base coupling H_bm is "
                    f"{np.round(got, 5).tolist()} at q={pose}, but the controllers' model "
                    f"(masses m1..m4, centres lg1, lg2) gives {np.round(want, 5).tolist()}; "
                    "the link masses or centres of mass disagree"
                )
