"""The fit's 95 % intervals: the toolbox's (its formula takes independent samples),
widened by the residuals' correlation time or the segments' jackknife."""

from __future__ import annotations

import math
from typing import Any

import numpy as np


def jackknife(flat: list[np.ndarray], jac: np.ndarray) -> np.ndarray:
    """Leave one segment out, linearised at the optimum (no rollouts): the fit moves by
    (H - J_iᵀJ_i)⁻¹ J_iᵀ r_i."""
    from scipy.stats import t as student

    n = len(flat)
    if n < 3 or jac.shape[0] != sum(len(r) for r in flat):
        return np.zeros(jac.shape[1])
    h = jac.T @ jac
    moves, row = [], 0
    for r in flat:
        ji = jac[row : row + len(r)]
        row += len(r)
        try:
            moves.append(np.linalg.solve(h - ji.T @ ji, ji.T @ r))
        except np.linalg.LinAlgError:
            return np.full(jac.shape[1], np.inf)
    d = np.array(moves)
    var = (n - 1) / n * np.sum((d - d.mean(axis=0)) ** 2, axis=0)
    return np.sqrt(var) * float(student.ppf(0.975, n - 1))


def correlation_time(pieces: list[np.ndarray], max_lag: int = 50) -> float:
    """1 + 2 Σ ρ_k over the segments, summed while ρ_k stays positive."""
    tau = 1.0
    var = sum(float(np.sum((p - p.mean()) ** 2)) for p in pieces)
    if var <= 0:
        return tau
    for k in range(1, max_lag):
        c = sum(
            float(np.sum((p[k:] - p.mean()) * (p[:-k] - p.mean()))) for p in pieces if len(p) > k
        )
        rho = c / var
        if rho <= 0.0:
            break
        tau += 2.0 * rho
    return tau


def holds(p: Any, half: float) -> bool:
    return bool(np.isfinite(half) and abs(float(p.value[0]) - float(p.nominal[0])) <= half)


def half_widths(problem: Any, opt: Any, result: Any) -> np.ndarray:
    """95 % half-widths: the toolbox's (measurement noise alone, independent samples),
    widened by the residuals' correlation time, or the segments' jackknife where that
    is wider (each segment starts from noisy sensor readings: an error shared by its
    samples, which the toolbox's formula cannot see)."""
    res, _, _ = problem.residual_fn()(opt.as_vector(), opt)
    flat = [np.asarray(r).ravel() for r in res]
    jac = np.asarray(result.jac)
    _cov, half = problem.sysid.calculate_intervals(flat, jac)
    n = len(problem.signals)
    cols = [np.asarray(r).reshape(-1, n) for r in res]
    tau = max(correlation_time([c[:, i] for c in cols]) for i in range(n))
    return np.maximum(np.asarray(half, dtype=float) * math.sqrt(tau), jackknife(flat, jac))
