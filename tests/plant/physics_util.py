"""Measurements shared by the physics tests (no assertions here)."""

from __future__ import annotations

import mujoco
import numpy as np

from server.control import model as am


def peaks(t: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Local maxima of x, refined by a parabola through the three samples."""
    i = np.where((x[1:-1] > x[:-2]) & (x[1:-1] >= x[2:]) & (x[1:-1] > 0))[0] + 1
    y0, y1, y2 = x[i - 1], x[i], x[i + 1]
    denom = y0 - 2 * y1 + y2
    off = 0.5 * (y0 - y2) / denom
    dt = t[1] - t[0]
    return t[i] + off * dt, y1 - 0.25 * (y0 - y2) * off


def free_decay_fit(t: np.ndarray, x: np.ndarray) -> tuple[float, float]:
    """(ω_n, ζ) of a lightly damped free oscillation, from its positive peaks."""
    tp, xp = peaks(t, x)
    # log decrement by a least-squares line through ln(peak) vs time: ln x = c − ζ ω_n t
    slope = np.polyfit(tp, np.log(xp), 1)[0]
    omega_d = 2 * np.pi / np.mean(np.diff(tp))
    sigma = -slope  # ζ ω_n
    omega_n = float(np.hypot(omega_d, sigma))
    return omega_n, float(sigma / omega_n)


def total_x_momentum(m: mujoco.MjModel, d: mujoco.MjData) -> float:
    full = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, full)
    return float(full[0] @ d.qvel)


def energy(m: mujoco.MjModel, d: mujoco.MjData, K_b: float) -> float:
    full = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, full)
    return float(0.5 * d.qvel @ full @ d.qvel + 0.5 * K_b * d.qpos[0] ** 2)


def integrate_base(t: np.ndarray, L: np.ndarray, p: am.PlantParams, x0: float, v0: float):
    """Integrate the exact base row of SPEC §2.3 independently of MuJoCo.

    With P = H_b ẋ_b + L (total x-momentum), the base row is Ṗ = −D_b ẋ_b − K_b x_b
    and ẋ_b = (P − L)/H_b, so only the logged coupling momentum L(t) is needed
    (no derivative of logged data).  Classical RK4, L linearly interpolated.
    """
    x, P = x0, p.H_b * v0 + L[0]
    out = np.empty_like(t)
    out[0] = x

    def f(xx, PP, LL):
        v = (PP - LL) / p.H_b
        return v, -p.D_b * v - p.K_b * xx

    for k in range(len(t) - 1):
        h = t[k + 1] - t[k]
        La, Lb = L[k], L[k + 1]
        Lm = 0.5 * (La + Lb)
        k1 = f(x, P, La)
        k2 = f(x + 0.5 * h * k1[0], P + 0.5 * h * k1[1], Lm)
        k3 = f(x + 0.5 * h * k2[0], P + 0.5 * h * k2[1], Lm)
        k4 = f(x + h * k3[0], P + h * k3[1], Lb)
        x += h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        P += h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        out[k + 1] = x
    return out
