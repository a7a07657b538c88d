"""Dual-arm symmetric motion (SPEC §4.2, paper §5.2): the lower arm mirrors the
upper arm about the y-axis, θ_l1 = π − θ_u1, θ_l2 = −θ_u2, so in velocities
θ̇_l = −θ̇_u.  The two coupling momenta cancel only if the arms start mirrored:
Σ m x of the lower arm is then minus the upper arm's at every instant."""

from __future__ import annotations

import math

from server.jit import jit


@jit
def mirror(dq_u1: float, dq_u2: float) -> tuple[float, float]:
    return -dq_u1, -dq_u2


def mirrored_posture(q_u1: float, q_u2: float) -> tuple[float, float]:
    """The lower-arm posture that mirrors the upper arm's."""
    return math.pi - q_u1, -q_u2
