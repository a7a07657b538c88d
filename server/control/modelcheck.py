"""The analytic model held against a model file (SPEC §2.5): the controllers drive
with `model.py`, so a file whose arms disagree with it would be driven wrongly.
Checked at start by `trep serve` and `trep replay`; also what the tests hold."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from server.control.controller import ControlConfig, Controller
from server.control.model import ArmParams, Chain, PlantParams, chain_fk, chain_h_bm
from server.errors import PlantError
from server.plant.sim import SITE_NAMES, SimConfig, SimPlant, links_of, load_model


def plant_params_from_model(model: mujoco.MjModel) -> PlantParams:
    """K_b, D_b and the total translating mass as the model file has them."""
    jid = model.joint("x_b").id
    return PlantParams(
        arm=ArmParams(),
        H_b=float(model.body_subtreemass[model.body("base").id]),
        K_b=float(model.jnt_stiffness[jid]),
        D_b=float(model.dof_damping[model.jnt_dofadr[jid]]),
    )


def chain_from_model(model: mujoco.MjModel, arm: str) -> Chain:
    """An arm's Chain from the model's own parameters: the link lengths from where each
    link's joint (and the tip site) sits, the first moments from the masses, all at
    zero joint angles (every link along +x).  `arm`: 'u' or 'l'."""
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    links = [
        model.body(f"{arm}_link{i}").id
        for i in range(1, 4)
        if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"{arm}_link{i}") >= 0
    ]
    ends = [data.xpos[b][0] for b in links[1:]] + [data.site_xpos[model.site(f"{arm}_tip").id][0]]
    lengths, moments = [], []
    for i, b in enumerate(links):
        x0 = data.xpos[b][0]
        outer = links[i + 1] if i + 1 < len(links) else -1
        own = [c for c in range(model.nbody) if _within(model, c, b) and
               (outer < 0 or not _within(model, c, outer))]  # fmt: skip
        beyond = model.body_subtreemass[outer] if outer >= 0 else 0.0
        lengths.append(float(ends[i] - x0))
        moments.append(float(sum(model.body_mass[c] * (data.xipos[c][0] - x0) for c in own)
                             + beyond * (ends[i] - x0)))  # fmt: skip
    return Chain(tuple(lengths), tuple(moments))


def _within(model: mujoco.MjModel, body: int, root: int) -> bool:
    """`body` is `root` or one of its descendants."""
    while body > 0:
        if body == root:
            return True
        body = model.body_parentid[body]
    return body == root


@dataclass(frozen=True)
class AnalyticModel:
    """What the controllers are built from: the base and, for a 3-link upper arm, its
    Chain (2-link arms are ArmParams, checked against the file)."""

    plant: PlantParams
    upper: Chain | None = None

    @property
    def links_u(self) -> int:
        return self.upper.links if self.upper is not None else 2

    def controller(self, cfg: ControlConfig, dt: float) -> Controller:
        return Controller(cfg, dt, self.plant.arm, self.plant, self.upper)


def analytic_model(model: mujoco.MjModel) -> AnalyticModel:
    """The controllers' model of a (checked) model file."""
    upper = chain_from_model(model, "u") if links_of(model) == 3 else None
    return AnalyticModel(plant_params_from_model(model), upper)


# Poses at which a model file must agree with the controllers' analytic model (a
# 3-link arm's third joint takes the second's angle, negated).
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
    chains = {"u": analytic_model(model).upper or arm.chain, "l": arm.chain}
    data = mujoco.MjData(model)
    mass = np.zeros((model.nv, model.nv))
    base = model.body("base").id
    n_u = chains["u"].links
    for pose in CHECK_POSES:
        pose_u = (*pose, -pose[1])[:n_u]
        data.qpos[:] = 0.0
        data.qpos[1:] = (*pose_u, *pose)
        mujoco.mj_forward(model, data)
        mujoco.mj_fullM(model, data, mass)
        for tag, site, arm_q, cols in (
            ("upper", SITE_NAMES[0], pose_u, slice(1, 1 + n_u)),
            ("lower", SITE_NAMES[1], pose, slice(1 + n_u, 3 + n_u)),
        ):
            ch = chains[tag[0]]
            tip = data.site_xpos[model.site(site).id][:2] - data.xpos[base][:2]
            want = chain_fk(ch, arm_q)
            if not np.allclose(tip, want, atol=1e-6):
                lengths = ", ".join(f"l{i + 1}={v:g}" for i, v in enumerate(ch.lengths))
                raise PlantError(
                    f"model file {path}: the {tag} arm's tip site '{site}' is at "
                    f"({tip[0]:.4f}, {tip[1]:.4f}) m at q={arm_q}, but the controllers' "
                    f"kinematics ({lengths} m) put it at "
                    f"({want[0]:.4f}, {want[1]:.4f}); the link lengths disagree"
                )
            got = mass[0, cols]
            want = chain_h_bm(ch, arm_q)
            if not np.allclose(got, want, rtol=1e-4, atol=1e-7):
                raise PlantError(
                    f"model file {path}: the {tag} arm's base coupling H_bm is "
                    f"{np.round(got, 5).tolist()} at q={arm_q}, but the controllers' model "
                    f"(masses m1..m4, centres lg1, lg2) gives {np.round(want, 5).tolist()}; "
                    "the link masses or centres of mass disagree"
                )
