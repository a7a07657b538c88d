"""Per-arm roles, their legal combinations and the named presets (SPEC §4.4).

Roles:
- `teleop`: follows the operator's stick through its IK method (`ik`); optionally
  projected onto its own reaction null space (`rns`, single-arm reactionless)
  and with vibration suppression layered on (`vs`).
- `hold`: zero joint velocity (the servos hold the posture).
- `mirror` (lower arm only): mirrors the upper arm about the y-axis.
- `compensate` (lower arm only): cancels the upper arm's coupling momentum.
- `suppress`: damps the base vibration with this arm, all the time.

`vs` on a teleop arm: `released` suppresses only while the stick is released
(the paper's JEMRMS/SFA-like use, preset vs-upper); `always` suppresses through
the range of H_bmᵀ all the time and leaves the null space to the operator.

A 3-link upper arm (model `redundant`, SPEC §4.5) has its own IK methods, `sc-e`
(SC on the extended Jacobian: tip and reactionless at once) and `pinv` (tip only);
its suppression (`vs`, role `suppress`) uses its self-motion, so the tip stays.
"""

from __future__ import annotations

from typing import Literal, get_args

from server.errors import ConfigError
from server.jit.codec import Declared, params_type

Role = Literal["teleop", "hold", "mirror", "compensate", "suppress"]
IK = Literal["sc", "dls", "jinv", "sc-e", "pinv"]
VSLayer = Literal["off", "released", "always"]
# The names in order: the compiled tick knows them by their index.
ROLES: tuple[str, ...] = get_args(Role)
IKS: tuple[str, ...] = get_args(IK)
VS_LAYERS: tuple[str, ...] = get_args(VSLayer)
IKS_2 = ("sc", "dls", "jinv")  # methods of a 2-link arm (a 2x2 J)
IKS_3 = ("sc-e", "pinv")  # methods of a 3-link arm (SPEC §4.5)


class ArmMode(Declared):
    role: Role = "hold"
    ik: IK = "sc"  # for teleop
    latch: bool = True  # SC sign latch, for teleop with ik = sc
    rns: bool = False  # teleop: project onto this arm's reaction null space
    vs: VSLayer = "off"  # teleop: vibration suppression layered on

    def suppresses(self) -> bool:
        return self.role == "suppress" or (self.role == "teleop" and self.vs != "off")


ArmModeParams = params_type(ArmMode)  # what the compiled tick reads of an arm's mode


def check_modes(upper: ArmMode, lower: ArmMode, links_u: int = 2) -> None:
    """Refuse combinations that cannot work, saying why (`links_u`: the upper arm's
    links in the model driven)."""
    for name, m, links in (("upper", upper, links_u), ("lower", lower, 2)):
        if m.role != "teleop" and (m.rns or m.vs != "off"):
            raise ConfigError(
                f"{name} arm: 'rns' and 'vs' apply only to a teleop arm, not to role '{m.role}'"
            )
        if m.rns and m.vs == "always":
            raise ConfigError(
                f"{name} arm: 'rns' with vs 'always' leaves the operator nothing "
                "(both use the null space); choose one"
            )
        if m.role == "teleop" and m.ik not in (IKS_3 if links == 3 else IKS_2):
            raise ConfigError(
                f"{name} arm has {links} links: ik '{m.ik}' "
                + ("works on a 2x2 Jacobian" if links == 3 else "needs a 3-link arm")
                + f"; use one of {', '.join(IKS_3 if links == 3 else IKS_2)}"
            )
    if links_u == 3:
        if upper.rns:
            raise ConfigError(
                "upper arm has 3 links: 'rns' is for a 2-link arm; ik 'sc-e' is "
                "reactionless by itself"
            )
        if lower.role == "mirror":
            raise ConfigError(
                "lower arm 'mirror' needs an upper arm like itself; the upper arm has 3 "
                "links and the lower 2"
            )
    if upper.role in ("mirror", "compensate"):
        raise ConfigError(
            f"upper arm cannot '{upper.role}': that role follows the upper arm, so "
            "only the lower arm can take it"
        )
    if lower.role in ("mirror", "compensate") and upper.role not in ("teleop", "suppress"):
        raise ConfigError(
            f"lower arm '{lower.role}' needs a moving upper arm (teleop or "
            f"suppress), not '{upper.role}'"
        )
    if upper.suppresses() and lower.suppresses():
        raise ConfigError(
            "only one arm may suppress vibration at a time (two would add their gains)"
        )
    if lower.role == "compensate" and upper.suppresses():
        raise ConfigError(
            "lower arm 'compensate' would cancel the upper arm's vibration "
            "suppression; use lower 'hold' or make the lower arm the suppressor"
        )
    if lower.role == "mirror" and upper.suppresses():
        raise ConfigError(
            "lower arm 'mirror' would cancel the upper arm's vibration "
            "suppression; use lower 'hold'"
        )


def _teleop(**kw) -> ArmMode:
    return ArmMode(role="teleop", **kw)


HOLD = ArmMode()

# Each preset names the modes of the two arms; every other setting keeps its value.
PRESETS_2: dict[str, dict[str, ArmMode]] = {
    "sc": {"upper": _teleop(), "lower": HOLD},
    "sc-nolatch": {"upper": _teleop(latch=False), "lower": HOLD},
    "dls": {"upper": _teleop(ik="dls"), "lower": HOLD},
    "jinv": {"upper": _teleop(ik="jinv"), "lower": HOLD},
    "reactionless-single": {"upper": _teleop(rns=True), "lower": HOLD},
    "reactionless-dual": {"upper": _teleop(), "lower": ArmMode(role="compensate")},
    "symmetric": {"upper": _teleop(), "lower": ArmMode(role="mirror")},
    "vs-upper": {"upper": _teleop(vs="released"), "lower": HOLD},
    "vs-lower": {"upper": _teleop(), "lower": ArmMode(role="suppress")},
}

# The presets of a 3-link upper arm (SPEC §4.5).  No 2-link preset carries over: each
# drives the upper arm by the 2x2 Jacobian a 3-link arm does not have.
PRESETS_3: dict[str, dict[str, ArmMode]] = {
    "redundant-free": {"upper": _teleop(ik="pinv"), "lower": HOLD},
    "redundant-reactionless": {"upper": _teleop(ik="sc-e"), "lower": HOLD},
    "redundant-vs": {"upper": _teleop(ik="sc-e", vs="always"), "lower": HOLD},
    "redundant-dual": {"upper": _teleop(ik="sc-e", vs="always"), "lower": _teleop()},
}

PRESETS: dict[str, dict[str, ArmMode]] = {**PRESETS_2, **PRESETS_3}

PRESET_HELP = {
    "sc": "upper arm SC with the sign latch; lower arm holds",
    "sc-nolatch": "SC re-evaluating the sign every tick (chatters at singularities)",
    "dls": "baseline: damped least squares with variable damping",
    "jinv": "baseline: inverse Jacobian with joint-speed clamping",
    "reactionless-single": "upper arm SC projected on its reaction null space",
    "reactionless-dual": "upper arm SC; lower arm cancels its reaction",
    "symmetric": "upper arm SC; lower arm mirrors it about the y-axis",
    "vs-upper": "upper arm SC; suppresses vibration whenever the stick is released",
    "vs-lower": "upper arm SC; lower arm suppresses vibration all the time",
    "redundant-free": "3-link arm: the tip by the damped pseudo-inverse of J (no reaction control)",
    "redundant-reactionless": "3-link arm: SC on the extended Jacobian, tip and no reaction",
    "redundant-vs": "3-link arm: SC-e, and its self-motion damps the base; the tip stays",
    "redundant-dual": "lower arm SC (right stick); the 3-link arm damps what it excites",
}


DEFAULT_PRESET = {2: "sc", 3: "redundant-reactionless"}  # by the upper arm's links


def presets_for(links_u: int) -> dict[str, dict[str, ArmMode]]:
    """The presets a model offers, by its upper arm's links."""
    return PRESETS_3 if links_u == 3 else PRESETS_2


def preset(name: str, links_u: int = 2) -> dict[str, ArmMode]:
    offered = presets_for(links_u)
    if name in offered:
        return offered[name]
    known = ", ".join(offered)
    if name in PRESETS:
        raise ConfigError(
            f"preset '{name}' is for a {5 - links_u}-link upper arm; this model's upper arm "
            f"has {links_u} links; its presets: {known}"
        )
    raise ConfigError(f"unknown preset '{name}'; known presets: {known}")
