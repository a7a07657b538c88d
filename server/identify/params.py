"""The parameters identification may fit (SPEC §14): their names, nominal values (the
belief: the model file and the host's calibration), bounds, and how each reaches the
model or the sensors."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import mujoco

from server.errors import TrepError
from server.plant.calibration import Calibration
from server.plant.model_values import set_physical
from server.signals import JOINT_SLOTS, JOINTS


class IdentifyError(TrepError):
    """Identification cannot run or cannot finish; the message says which input."""


@dataclass(frozen=True)
class ParamDef:
    name: str
    unit: str
    nominal: Callable[[mujoco.MjSpec, Calibration], float]
    bounds: Callable[[float], tuple[float, float]]
    # the excitation that determines it, for the report when the data did not
    excitation: str
    sensing: bool = False  # applied to the recorded signals, not to the model


def _rel(lo: float, hi: float) -> Callable[[float], tuple[float, float]]:
    return lambda v: (lo * v, hi * v)


def _friction_bounds(v: float) -> tuple[float, float]:
    return 0.0, max(4.0 * v, 0.2)


def _servo(j: str) -> str:
    return f"servo_{j}"


def _defs() -> dict[str, ParamDef]:
    d: list[ParamDef] = [
        ParamDef(
            "base.stiffness",
            "N/m",
            lambda s, c: float(s.joint("x_b").stiffness[0]),
            _rel(0.5, 2.0),
            "a base excitation and its free decay (the resonance)",
        ),
        ParamDef(
            "base.damping",
            "N s/m",
            lambda s, c: float(s.joint("x_b").damping[0]),
            _rel(0.2, 5.0),
            "a free decay of the base, several periods long",
        ),
        ParamDef(
            "base.mass",
            "kg",
            lambda s, c: float(s.body("base").mass),
            _rel(0.5, 2.0),
            "a weighing; else both arms moving against the base",
        ),
        ParamDef(
            "payload.u",
            "kg",
            lambda s, c: float(s.body("u_tip_payload").mass),
            _rel(0.2, 3.0),
            "the upper arm's shoulder swept fast (its reaction on the base)",
        ),
        ParamDef(
            "payload.l",
            "kg",
            lambda s, c: float(s.body("l_tip_payload").mass),
            _rel(0.2, 3.0),
            "the lower arm's shoulder swept fast (its reaction on the base)",
        ),
        ParamDef(
            "gauge.gain",
            "V/m",
            lambda s, c: c.strain.volts_per_metre,
            _rel(0.5, 2.0),
            "a base deflection of known size, or a weighed base",
            sensing=True,
        ),
        ParamDef(
            "gauge.zero",
            "V",
            lambda s, c: c.strain.zero_volts,
            lambda v: (v - 1.0, v + 1.0),
            "the base at rest",
            sensing=True,
        ),
    ]
    for j in JOINT_SLOTS:  # (u3: the redundant arm's, SPEC §2.6)
        d += [
            ParamDef(
                f"servo.kv.{j}",
                "N m s/rad",
                lambda s, c, j=j: float(s.actuator(_servo(j)).gainprm[0]),
                _rel(0.3, 3.0),
                f"chirps on joint {j} up to its servo bandwidth (tens of Hz)",
            ),
            ParamDef(
                f"friction.{j}",
                "N m",
                lambda s, c, j=j: float(s.joint(f"q_{j}").frictionloss),
                _friction_bounds,
                f"slow sweeps and reversals of joint {j}",
            ),
        ]
    # (the I/O box's D/A converters: one per joint of the two 2-link arms)
    d += [
        ParamDef(
            f"dac.gain.{j}",
            "1",
            lambda s, c, i=i: c.dac.gain[i],
            _rel(0.5, 2.0),
            f"steady speeds on joint {j} (the encoders against the command)",
        )
        for i, j in enumerate(JOINTS)
    ]
    return {p.name: p for p in d}


PARAMS: dict[str, ParamDef] = _defs()


def joint_of(name: str) -> str | None:
    """The joint a parameter belongs to (servo.kv.u3: u3), None for the base's and others."""
    head, _, j = name.rpartition(".")
    return j if head in ("servo.kv", "friction", "dac.gain") else None


def default_fit(joints: tuple[str, ...] = JOINTS) -> tuple[str, ...]:
    """Every parameter of a model with these joints but the weighed base mass (weighed
    parts are inputs, not unknowns: fitted only when asked, SPEC §14)."""
    return tuple(
        n for n in PARAMS if n != "base.mass" and (joint_of(n) is None or joint_of(n) in joints)
    )


DEFAULT_FIT: tuple[str, ...] = default_fit()


def parse_fit(text: str | None) -> tuple[str, ...]:
    """`--fit NAME,...` checked against the known names; None: the default set."""
    if text is None:
        return DEFAULT_FIT
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    bad = [n for n in names if n not in PARAMS]
    if bad or not names:
        raise IdentifyError(
            f"--fit: unknown parameter {', '.join(bad) or '(none given)'}; "
            f"known: {', '.join(PARAMS)}"
        )
    if len(set(names)) != len(names):
        raise IdentifyError("--fit: a parameter is named twice")
    return names


def apply_to_spec(spec: mujoco.MjSpec, values: dict[str, float], cal: Calibration) -> None:
    """The model-side values into `spec` (the sensing side is applied to the signals).
    A D/A gain g against the host's belief g_host makes the servo drive g/g_host of the
    commanded speed: the velocity actuator's gain, its damping term unchanged."""
    for name, v in values.items():
        set_physical(spec, name, v)
    for j in JOINT_SLOTS:
        act = spec.actuator(_servo(j))
        if act is None:  # (no u3 on a 2-link arm)
            continue
        kv = values.get(f"servo.kv.{j}", float(act.gainprm[0]))
        g = 1.0  # (u3 has no D/A of the box's)
        if j in JOINTS:
            i = JOINTS.index(j)
            g = values.get(f"dac.gain.{j}", cal.dac.gain[i]) / cal.dac.gain[i]
        act.gainprm[0] = kv * g
        act.biasprm[2] = -kv
