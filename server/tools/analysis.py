"""Figures of merit measured from a state log (§8.2 columns), shared by the test
suite and `trep experiments` so that both report the same numbers."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from numpy.typing import NDArray

from server.control import model as am
from server.signals import LOG_COLUMNS, ROW_COLUMNS, joints

Array = NDArray[np.float64]


class Log(Mapping[str, Array]):
    """A state log by column name: log["q_u2"], or log.q_u2.  Rows as the tick makes
    them (ROW_COLUMNS) or as a 2-link model's CSV has them (LOG_COLUMNS), told by their
    width unless `columns` says; `links_u` is the model's upper arm."""

    def __init__(
        self, data: Array, columns: tuple[str, ...] | None = None, links_u: int = 2
    ) -> None:
        self.data = data
        if columns is None:
            columns = ROW_COLUMNS if data.shape[1] == len(ROW_COLUMNS) else LOG_COLUMNS
        self._index = {c: i for i, c in enumerate(columns)}
        self.links_u = links_u

    def __getitem__(self, name: str) -> Array:
        return self.data[:, self._index[name]]

    def __getattr__(self, name: str) -> Array:
        try:
            return self.data[:, self.__dict__["_index"][name]]
        except KeyError:
            raise AttributeError(name) from None

    def __iter__(self):
        return iter(self._index)

    def __len__(self) -> int:
        return len(self.data)


def release_time(log: Log, after: float, arm: str = "u") -> float:
    """First tick at or after `after` s where the arm's tip command is zero."""
    t = log.t
    idx = np.where((t >= after) & (np.hypot(log[f"cmd_{arm}_x"], log[f"cmd_{arm}_y"]) == 0))[0]
    if len(idx) == 0:
        raise ValueError(f"the {arm} command is never released after t = {after}")
    return float(t[idx[0]])


def settle_time(
    log: Log,
    t0: float,
    t1: float | None = None,
    frac: float = 0.05,
    lookback: float = 0.6,
    floor: float = 0.0,
) -> tuple[float, float]:
    """(amplitude, settle time) of the base after t0.

    amplitude = peak |x_b| in [t0 − lookback, t0 + 0.3] (the vibration at release);
    settle time = from t0 to the last tick in [t0, t1) where |x_b| exceeds frac of
    it (and `floor`, m).  t1 (default: end of log) bounds the window, e.g. before the
    deadman drops.
    """
    t, x = log.t, np.abs(log.x_b)
    t1 = float(t[-1]) + 1e-9 if t1 is None else t1
    amp = float(np.max(x[(t >= t0 - lookback) & (t < t0 + 0.3)]))
    win = (t >= t0) & (t < t1)
    above = np.where(win & (x > max(frac * amp, floor)))[0]
    return amp, (float(t[above[-1]]) - t0 if len(above) else 0.0)


def peak_deflection(log: Log, t0: float = 0.0, t1: float = np.inf) -> float:
    sel = (log.t >= t0) & (log.t < t1)
    return float(np.max(np.abs(log.x_b[sel])))


def joint_travel(log: Log, arm: str = "u") -> float:
    """Total joint-angle travel of one arm, rad (did it really move?)."""
    n = log.links_u if arm == "u" else 2
    return float(sum(np.sum(np.abs(np.diff(log[f"q_{arm}{i}"]))) for i in range(1, n + 1)))


def mean_joint_speed(log: Log, t0: float, t1: float, arm: str) -> float:
    sel = (log.t >= t0) & (log.t < t1)
    return float(np.mean(np.abs(np.c_[log[f"dq_{arm}1"][sel], log[f"dq_{arm}2"][sel]])))


def max_joint_speed(log: Log, commanded: bool = True) -> float:
    pre = "dq_cmd_" if commanded else "dq_"
    return float(np.max(np.abs(np.c_[tuple(log[f"{pre}{j}"] for j in joints(log.links_u))])))


def direction_error_deg(
    log: Log, sc_sign: bool, arm: str = "u", params: am.ArmParams | None = None
) -> Array:
    """The ticks of direction_error_series where the arm was commanded and moved."""
    e = direction_error_series(log, sc_sign, arm, params)
    return e[~np.isnan(e)]


def direction_error_series(
    log: Log, sc_sign: bool, arm: str = "u", params: am.ArmParams | None = None
) -> Array:
    """Per tick, the angle between the commanded tip velocity J(q)·θ̇_cmd and what
    was asked (NaN where the operator does not command or the arm does not move).
    With `sc_sign`, what was asked is SC's promise σ·sgn(det J)·u_r (−u_r while a
    latched sign mismatches).
    """
    p = params or am.ArmParams()
    n = log.links_u if arm == "u" else 2
    chain = am.redundant_chain(p) if n == 3 else p.chain
    q = np.c_[tuple(log[f"q_{arm}{i}"] for i in range(1, n + 1))]
    dq = np.c_[tuple(log[f"dq_cmd_{arm}{i}"] for i in range(1, n + 1))]
    tip = np.einsum("nij,nj->ni", am.chain_jacobian(chain, q), dq)
    cmd = np.c_[log[f"cmd_{arm}_x"], log[f"cmd_{arm}_y"]]
    if sc_sign:
        det = log["det_je_u"] if n == 3 else log[f"det_j_{arm}"]
        cmd = cmd * (log[f"sigma_{arm}"] * np.where(det == 0, 1.0, np.sign(det)))[:, None]
    moving = (np.linalg.norm(cmd, axis=1) > 0) & (np.linalg.norm(tip, axis=1) > 1e-12)
    a, b = tip[moving], cmd[moving]
    c = np.sum(a * b, axis=1) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1))
    out = np.full(len(tip), np.nan)
    out[moving] = np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))
    return out


def summary(log: Log, sc_sign: bool) -> dict[str, float | int | bool | None]:
    """The figures `trep compare` tabulates (SPEC §8.1) of a whole log: the same
    accumulator a replay feeds piece by piece, so the two agree to the bit."""
    from server.tools.figures import Figures

    cols = tuple(log)
    if cols != ROW_COLUMNS[: len(cols)]:
        raise ValueError("summary: the log's columns are not the tick's (ROW_COLUMNS)")
    figs = Figures(log.links_u, sc_sign)
    figs.add(log.data)
    return figs.finish()
