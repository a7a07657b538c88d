"""The controllers' own analytic model of one planar 2-link arm on the base (SPEC §2).

Every function takes joint angles `q` with the two joints in the last axis, so the
same code serves one posture (shape (2,)) in the loop and a whole log (shape
(N, 2)) in analysis and tests.  Angles follow SPEC §2.1: q1 from +x, q2 relative to
link 1, counter-clockwise positive.  Positions are relative to the shoulder (the
base point).  The tests hold all of this against MuJoCo's model.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from functools import cached_property
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from server.jit import jit
from server.plant.base import HOME as HOME  # the plant's home posture is the model's


@dataclass(frozen=True)
class ArmParams:
    """Link parameters of one arm (paper Table 1)."""

    l1: float = 0.1
    l2: float = 0.1
    lg1: float = 0.05
    lg2: float = 0.05
    m1: float = 0.025  # link 1
    m2: float = 0.285  # elbow drive, point mass at distance l1
    m3: float = 0.025  # link 2
    m4: float = 0.095  # tip payload, point mass at the tip
    I1: float = 1.35e-2
    I2: float = 3.07e-3

    @property
    def mass(self) -> float:
        return self.m1 + self.m2 + self.m3 + self.m4

    @cached_property
    def c1(self) -> float:
        """First moment of mass about the shoulder carried by link 1's angle."""
        return self.m1 * self.lg1 + (self.m2 + self.m3 + self.m4) * self.l1

    @cached_property
    def c2(self) -> float:
        """First moment of mass about the elbow carried by link 2's angle."""
        return self.m3 * self.lg2 + self.m4 * self.l2

    @property
    def geometry(self) -> tuple[float, float, float, float]:
        """(l1, l2, c1, c2): what the compiled kinematics take."""
        return (self.l1, self.l2, self.c1, self.c2)

    @property
    def chain(self) -> Chain:
        return Chain((self.l1, self.l2), (self.c1, self.c2))


@dataclass(frozen=True)
class PlantParams:
    """The base of the FSMS, translating along x (Table 2)."""

    H_b: float = 2.37  # composite translating mass, both arms included
    K_b: float = 293.0
    D_b: float = 2.12

    @property
    def omega_n(self) -> float:
        return float(np.sqrt(self.K_b / self.H_b))

    @property
    def zeta(self) -> float:
        return self.D_b / (2.0 * np.sqrt(self.K_b * self.H_b))


@dataclass(frozen=True)
class Chain:
    """One planar arm of any number of links, as the controllers model it: the link
    lengths l_i and the first moments c_i, each the mass carried by link i's absolute
    angle φ_i = q_1 + … + q_i times its lever (Σ m x = Σ c_i cos φ_i).  Built from the
    model file (modelcheck.chain_from_model) or from ArmParams (`ArmParams.chain`)."""

    lengths: tuple[float, ...]
    moments: tuple[float, ...]

    @property
    def links(self) -> int:
        return len(self.lengths)

    @property
    def geometry(self) -> tuple[float, ...]:
        """(l_1 … l_n, c_1 … c_n): what the compiled kinematics take."""
        return (*self.lengths, *self.moments)


@dataclass(frozen=True)
class AnalyticModel:
    """What the controllers are built from: the base and each arm's Chain.  Built from
    the model file (modelcheck.analytic_model, any number of links, SPEC §2.6); the
    default is the shipped 2-link TREP of Table 1."""

    plant: PlantParams = field(default_factory=PlantParams)
    upper: Chain = field(default_factory=lambda: ArmParams().chain)
    lower: Chain = field(default_factory=lambda: ArmParams().chain)
    # The command each drive needs to break its Coulomb friction (frictionloss / kv, the
    # joint slots u1 u2 u3 l1 l2, rad/s): the homing's feed-forward; 0 where none.
    breakaway: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)

    @property
    def links_u(self) -> int:
        return self.upper.links


def redundant_chain(p: ArmParams | None = None) -> Chain:
    """The 3-link upper arm of SPEC §2.6: link 3 a copy of link 2, joint 3's drive a
    point mass m2 at the end of link 2, the payload m4 at the end of link 3."""
    p = p or ArmParams()
    l3, lg3, m5 = p.l2, p.lg2, p.m3  # link 3 = link 2
    beyond1 = p.m2 + p.m3 + p.m2 + m5 + p.m4
    beyond2 = p.m2 + m5 + p.m4
    return Chain(
        (p.l1, p.l2, l3),
        (p.m1 * p.lg1 + beyond1 * p.l1, p.m3 * p.lg2 + beyond2 * p.l2, m5 * lg3 + p.m4 * l3),
    )


@functools.lru_cache(maxsize=8)
def det_e_max(ch: Chain) -> float:
    """The largest |det J_e| of a 3-link arm over its joints (a grid, then the best
    point refined): the scale of what counts as zero or singular for it."""
    g = np.linspace(-np.pi, np.pi, 25)
    q = np.stack(np.meshgrid(g, g, g, indexing="ij"), axis=-1).reshape(-1, 3)
    d = np.abs(np.linalg.det(extended_jacobian(ch, q)))
    best = q[np.argmax(d)]
    fine = best + np.stack(
        np.meshgrid(*[np.linspace(-0.26, 0.26, 13)] * 3, indexing="ij"), axis=-1
    ).reshape(-1, 3)
    return float(np.abs(np.linalg.det(extended_jacobian(ch, fine))).max())


def _angles(q: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.cumsum(q, axis=-1)


def chain_fk(ch: Chain, q: ArrayLike) -> NDArray[np.float64]:
    """Tip position of an n-link arm, shape (..., 2)."""
    phi = _angles(np.asarray(q, dtype=float))
    lengths = np.asarray(ch.lengths)
    return np.stack(((lengths * np.cos(phi)).sum(-1), (lengths * np.sin(phi)).sum(-1)), axis=-1)


def _tail_sums(a: NDArray[np.float64]) -> NDArray[np.float64]:
    """s_j = Σ_{i ≥ j} a_i along the last axis (joint j moves every link from j on)."""
    return np.flip(np.cumsum(np.flip(a, -1), -1), -1)


def chain_jacobian(ch: Chain, q: ArrayLike) -> NDArray[np.float64]:
    """Tip Jacobian of an n-link arm, shape (..., 2, n)."""
    phi = _angles(np.asarray(q, dtype=float))
    lengths = np.asarray(ch.lengths)
    return np.stack(
        (_tail_sums(-lengths * np.sin(phi)), _tail_sums(lengths * np.cos(phi))), axis=-2
    )


def chain_h_bm(ch: Chain, q: ArrayLike) -> NDArray[np.float64]:
    """H_bm = d(Σ m x)/dq of an n-link arm, shape (..., n)."""
    phi = _angles(np.asarray(q, dtype=float))
    return _tail_sums(-np.asarray(ch.moments) * np.sin(phi))


def extended_jacobian(ch: Chain, q: ArrayLike) -> NDArray[np.float64]:
    """J_e = [J; H_bm] of a 3-link arm, shape (..., 3, 3) (SPEC §4.5)."""
    return np.concatenate((chain_jacobian(ch, q), chain_h_bm(ch, q)[..., None, :]), axis=-2)


def fk(p: ArmParams, q: ArrayLike) -> NDArray[np.float64]:
    """Tip position relative to the shoulder, shape (..., 2)."""
    q = np.asarray(q, dtype=float)
    q1, q12 = q[..., 0], q[..., 0] + q[..., 1]
    return np.stack(
        (p.l1 * np.cos(q1) + p.l2 * np.cos(q12), p.l1 * np.sin(q1) + p.l2 * np.sin(q12)), axis=-1
    )


def jacobian(p: ArmParams, q: ArrayLike) -> NDArray[np.float64]:
    """Tip Jacobian d(fk)/dq, shape (..., 2, 2)."""
    q = np.asarray(q, dtype=float)
    q1, q12 = q[..., 0], q[..., 0] + q[..., 1]
    s1, c1, s12, c12 = np.sin(q1), np.cos(q1), np.sin(q12), np.cos(q12)
    row_x = np.stack((-p.l1 * s1 - p.l2 * s12, -p.l2 * s12), axis=-1)
    row_y = np.stack((p.l1 * c1 + p.l2 * c12, p.l2 * c12), axis=-1)
    return np.stack((row_x, row_y), axis=-2)


def det_j(p: ArmParams, q: ArrayLike) -> NDArray[np.float64] | float:
    """det J = l1 l2 sin(q2): zero stretched (q2 = 0) and folded (q2 = ±π)."""
    q = np.asarray(q, dtype=float)
    return p.l1 * p.l2 * np.sin(q[..., 1])


def adjugate(J: ArrayLike) -> NDArray[np.float64]:
    """adj(J) of 2x2 matrices, shape (..., 2, 2); J @ adj(J) = det(J) I."""
    J = np.asarray(J, dtype=float)
    a, b, c, d = J[..., 0, 0], J[..., 0, 1], J[..., 1, 0], J[..., 1, 1]
    return np.stack((np.stack((d, -b), axis=-1), np.stack((-c, a), axis=-1)), axis=-2)


def h_bm(p: ArmParams, q: ArrayLike) -> NDArray[np.float64]:
    """Inertia-coupling row H_bm = d(Σ m_i x_i)/dq of one arm, shape (..., 2).

    Σ m_i x_i = c1 cos(q1) + c2 cos(q1 + q2) relative to the base, so the arm's
    coupling momentum is L = H_bm · dq, and H_bm is the base/arm off-diagonal block
    of the full mass matrix.
    """
    q = np.asarray(q, dtype=float)
    s1, s12 = np.sin(q[..., 0]), np.sin(q[..., 0] + q[..., 1])
    return np.stack((-p.c1 * s1 - p.c2 * s12, -p.c2 * s12), axis=-1)


def mass_moment_x(p: ArmParams, q: ArrayLike) -> NDArray[np.float64] | float:
    """Σ m_i x_i of one arm relative to the shoulder (its centre of mass times its mass)."""
    q = np.asarray(q, dtype=float)
    return p.c1 * np.cos(q[..., 0]) + p.c2 * np.cos(q[..., 0] + q[..., 1])


def coupling_momentum(p: ArmParams, q: ArrayLike, dq: ArrayLike) -> NDArray[np.float64] | float:
    """L = H_bm(q) · dq, the arm's share of the system's x-momentum."""
    return np.sum(h_bm(p, q) * np.asarray(dq, dtype=float), axis=-1)


class ArmKin(NamedTuple):
    """Everything a controller needs about one posture, computed once per tick.

    Scalar twin of the vectorised functions above, compiled with the rest of the
    tick; tests/control/test_model.py holds the two equal.
    """

    x: float
    y: float
    j11: float
    j12: float
    j21: float
    j22: float
    det: float
    hbm1: float
    hbm2: float


@jit
def arm_kin(g: tuple[float, float, float, float], q1: float, q2: float) -> ArmKin:
    """Tip, J, det J and H_bm at (q1, q2); `g` is ArmParams.geometry."""
    l1, l2, k1, k2 = g
    s1, c1 = math.sin(q1), math.cos(q1)
    s12, c12 = math.sin(q1 + q2), math.cos(q1 + q2)
    x = l1 * c1 + l2 * c12
    y = l1 * s1 + l2 * s12
    return ArmKin(
        x, y, -y, -l2 * s12, x, l2 * c12, l1 * l2 * math.sin(q2), -k1 * s1 - k2 * s12, -k2 * s12
    )


@jit
def adj_mul(k: ArmKin, ux: float, uy: float) -> tuple[float, float]:
    """adj(J) @ u."""
    return k.j22 * ux - k.j12 * uy, -k.j21 * ux + k.j11 * uy


@jit
def j_mul(k: ArmKin, d1: float, d2: float) -> tuple[float, float]:
    """J @ dq."""
    return k.j11 * d1 + k.j12 * d2, k.j21 * d1 + k.j22 * d2


class Arm3Kin(NamedTuple):
    """The same for a 3-link arm (SPEC §4.5): tip, J (2x3, rows j1 j2), h = H_bm,
    n_J = j1 × j2 (the self-motion, J n_J = 0), det J_e = h · n_J and |n_J|."""

    x: float
    y: float
    j11: float
    j12: float
    j13: float
    j21: float
    j22: float
    j23: float
    h1: float
    h2: float
    h3: float
    n1: float
    n2: float
    n3: float
    det_e: float
    manip: float  # |n_J| = √det(J Jᵀ), m²: zero when the links align


@jit
def arm3_kin(
    g: tuple[float, float, float, float, float, float], q1: float, q2: float, q3: float
) -> Arm3Kin:
    """Arm3Kin at (q1, q2, q3); `g` is Chain.geometry (l1 l2 l3 c1 c2 c3)."""
    l1, l2, l3, k1, k2, k3 = g
    a1, a2 = q1, q1 + q2
    a3 = a2 + q3
    s1, c1, s2, c2, s3, c3 = (
        math.sin(a1),
        math.cos(a1),
        math.sin(a2),
        math.cos(a2),
        math.sin(a3),
        math.cos(a3),
    )
    j13, j23 = -l3 * s3, l3 * c3
    j12, j22 = j13 - l2 * s2, j23 + l2 * c2
    j11, j21 = j12 - l1 * s1, j22 + l1 * c1
    h3 = -k3 * s3
    h2 = h3 - k2 * s2
    h1 = h2 - k1 * s1
    n1 = j12 * j23 - j13 * j22
    n2 = j13 * j21 - j11 * j23
    n3 = j11 * j22 - j12 * j21
    return Arm3Kin(
        j21,
        -j11,
        j11,
        j12,
        j13,
        j21,
        j22,
        j23,
        h1,
        h2,
        h3,
        n1,
        n2,
        n3,
        h1 * n1 + h2 * n2 + h3 * n3,
        math.sqrt(n1 * n1 + n2 * n2 + n3 * n3),
    )


@jit
def adj_e_mul(k: Arm3Kin, ux: float, uy: float) -> tuple[float, float, float]:
    """adj(J_e) [u; 0] = u_x (j2 × h) + u_y (h × j1): the columns of the adjugate are
    the cross products of the other two rows."""
    a1 = ux * (k.j22 * k.h3 - k.j23 * k.h2) + uy * (k.h2 * k.j13 - k.h3 * k.j12)
    a2 = ux * (k.j23 * k.h1 - k.j21 * k.h3) + uy * (k.h3 * k.j11 - k.h1 * k.j13)
    a3 = ux * (k.j21 * k.h2 - k.j22 * k.h1) + uy * (k.h1 * k.j12 - k.h2 * k.j11)
    return a1, a2, a3


def chain_points(ch: Chain, q: ArrayLike) -> NDArray[np.float64]:
    """The shoulder, every joint after it and the tip of an n-link arm, shape (n+1, 2)
    (for drawing)."""
    phi = _angles(np.asarray(q, dtype=float))
    steps = np.asarray(ch.lengths)[:, None] * np.stack((np.cos(phi), np.sin(phi)), axis=-1)
    return np.vstack((np.zeros(2), np.cumsum(steps, axis=0)))


def elbow(p: ArmParams, q1: float) -> tuple[float, float]:
    """The elbow relative to the shoulder (for drawing; the tip is `arm_kin`'s x, y)."""
    return p.l1 * math.cos(q1), p.l1 * math.sin(q1)


@jit
def sgn(x: float) -> int:
    if x > 0.0:
        return 1
    if x < 0.0:
        return -1
    return 0
