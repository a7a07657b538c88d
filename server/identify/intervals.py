"""What widens the toolbox's intervals (its formula takes independent samples): the
residuals' correlation time, and the segments' jackknife."""

from __future__ import annotations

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
