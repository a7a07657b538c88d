"""A model's physical parameters by their fit names (SPEC §14), written into its MjSpec:
one mapping for the identification (identify/params.py) and the band's members, who
play a robot drawn within a fit's intervals (ground/ensemble.py)."""

from __future__ import annotations

from typing import Any


def set_physical(spec: Any, name: str, value: float) -> bool:
    """`name`'s value into `spec` (an MjSpec); False for a name that is none of the
    base's, the payloads' or the joints' friction (the servos' and the sensing side are
    each caller's own)."""
    if name == "base.stiffness":
        spec.joint("x_b").stiffness[0] = value
    elif name == "base.damping":
        spec.joint("x_b").damping[0] = value
    elif name == "base.mass":
        spec.body("base").mass = value
    elif name.startswith("payload."):
        spec.body(f"{name[-1]}_tip_payload").mass = value
    elif name.startswith("friction."):
        spec.joint(f"q_{name.split('.')[1]}").frictionloss = value
    else:
        return False
    return True
