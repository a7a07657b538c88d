"""The controllers' analytic model read from a model file and held against it (SPEC
§2.5, §2.6): the link lengths and first moments of both arms, for any number of
links, and the base's mass, stiffness and damping come from the file; MuJoCo's own
kinematics and mass matrix then check that the file is a planar chain the model can
describe.  Checked at start by `trep serve` and `trep replay`; also what the tests
hold."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np

from server.control.model import AnalyticModel, Chain, PlantParams, chain_fk, chain_h_bm
from server.errors import PlantError
from server.plant.sim import SITE_NAMES, SimConfig, SimPlant, load_model


def plant_params_from_model(model: mujoco.MjModel) -> PlantParams:
    """K_b, D_b and the total translating mass as the model file has them."""
    jid = model.joint("x_b").id
    return PlantParams(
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
        own = [
            c
            for c in range(model.nbody)
            if _within(model, c, b) and (outer < 0 or not _within(model, c, outer))
        ]
        beyond = model.body_subtreemass[outer] if outer >= 0 else 0.0
        lengths.append(float(ends[i] - x0))
        moments.append(
            float(
                sum(model.body_mass[c] * (data.xipos[c][0] - x0) for c in own)
                + beyond * (ends[i] - x0)
            )
        )
    return Chain(tuple(lengths), tuple(moments))


def _within(model: mujoco.MjModel, body: int, root: int) -> bool:
    """`body` is `root` or one of its descendants."""
    while body > 0:
        if body == root:
            return True
        body = model.body_parentid[body]
    return body == root


def analytic_model(model: mujoco.MjModel) -> AnalyticModel:
    """The controllers' model of a model file: the base and both arms, read from the
    file for any number of links (SPEC §2.6); check_model holds it against MuJoCo."""
    return AnalyticModel(
        plant_params_from_model(model),
        chain_from_model(model, "u"),
        chain_from_model(model, "l"),
        breakaway_from_model(model),
    )


def breakaway_from_model(model: mujoco.MjModel) -> tuple[float, float, float, float, float]:
    """Each drive's frictionloss over its velocity servo's gain kv, in the joint slots
    (u1 u2 u3 l1 l2; u3 0 on a 2-link upper arm): below that command it holds still."""
    out = [0.0] * 5
    slots = ("u1", "u2", "u3", "l1", "l2")
    for i in range(model.nu):
        jid = int(model.actuator_trnid[i, 0])
        name = model.joint(jid).name
        kv = float(model.actuator_gainprm[i, 0])
        friction = float(model.dof_frictionloss[model.jnt_dofadr[jid]])
        if name.startswith("q_") and name[2:] in slots and kv > 0.0:
            out[slots.index(name[2:])] = friction / kv
    return (out[0], out[1], out[2], out[3], out[4])


# Poses at which a model file must agree with the controllers' analytic model (a
# 3-link arm's third joint takes the second's angle, negated).
CHECK_POSES = ((np.pi / 2, 0.0), (0.3, 1.2), (2.0, -0.8), (-1.0, 2.5))


def check_model(path: Path) -> None:
    """Load a model file and check it is a TREP the controllers can drive.

    The controllers' model is read from the file (analytic_model): edited link
    lengths, masses and base parameters are adopted.  What it cannot describe is
    refused, naming what disagrees: arms that are not planar chains along their links
    (a link or a centre of mass off its axis), a lower arm not of 2 links, a base with
    no spring.  Raises PlantError.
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
    am = analytic_model(model)
    chains = {"u": am.upper, "l": am.lower}
    if am.lower.links != 2:
        raise PlantError(
            f"model file {path}: the lower arm has {am.lower.links} links, "
            "the controllers drive a 2-link lower arm (SPEC §2.6)"
        )
    for tag, ch in chains.items():
        if not all(v > 0 for v in ch.lengths):
            lengths = ", ".join(f"l{i + 1}={v:g}" for i, v in enumerate(ch.lengths))
            raise PlantError(
                f"model file {path}: the {'upper' if tag == 'u' else 'lower'} "
                f"arm's link lengths must be > 0 along +x at zero angles, "
                f"got {lengths} m"
            )
    data = mujoco.MjData(model)
    mass = np.zeros((model.nv, model.nv))
    base = model.body("base").id
    n_u = am.links_u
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
                    f"({tip[0]:.4f}, {tip[1]:.4f}) m at q={arm_q}, but a planar chain of its "
                    f"link lengths ({lengths} m, read at zero angles) puts it at "
                    f"({want[0]:.4f}, {want[1]:.4f}): a link or the tip site is off its "
                    "link's axis, which the controllers' model cannot describe"
                )
            got = mass[0, cols]
            want = chain_h_bm(ch, arm_q)
            if not np.allclose(got, want, rtol=1e-4, atol=1e-7):
                raise PlantError(
                    f"model file {path}: the {tag} arm's base coupling H_bm is "
                    f"{np.round(got, 5).tolist()} at q={arm_q}, but its first moments "
                    f"({', '.join(f'{v:g}' for v in ch.moments)} kg m, read at zero angles) "
                    f"give {np.round(want, 5).tolist()}: a centre of mass is off its "
                    "link's axis, which the controllers' model cannot describe"
                )
