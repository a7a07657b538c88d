"""The §8.1 figures of one replay, accumulated piece by piece as it runs (SPEC §9.1):
what `trep compare` and `trep sweep` tabulate, and what `analysis.summary` gives for a
whole log.  Nothing holds the log: a worker keeps the last second of |x_b| and one
direction error per moving tick (8 bytes), ~30 MB for an hour-long input.

Rows are taken in blocks of BLOCK (the caller's pieces re-cut), so every figure has the
same bits however the replay was cut into pieces, a whole log included."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from server.control import model as am
from server.signals import ROW_COLUMNS, joints

Array = NDArray[np.float64]

BLOCK = 4096  # rows per step of the accumulator
SETTLE_FRAC = 0.05  # settled: |x_b| below 5 % of the vibration at the last release
LOOKBACK_S = 0.6  # the vibration at release: peak |x_b| in [t0 − 0.6, t0 + 0.3)
AHEAD_S = 0.3
STILL_M = 1e-6  # a base deflection below a micrometre is still (the gauge's LSB is 4.9 µm)

_COL = {c: i for i, c in enumerate(ROW_COLUMNS)}


class Figures:
    """start → add(rows)… → finish(): the figures of one replay.  `rows` are the tick's
    own (ROW_COLUMNS); `sc_sign`: the upper arm is judged against SC's promise
    σ·sgn(det J)·u (an SC method), else against u."""

    def __init__(self, links_u: int, sc_sign: bool, chain_u: am.Chain | None = None) -> None:
        self.links_u, self.sc_sign = links_u, sc_sign
        self.chain = chain_u or (am.redundant_chain() if links_u == 3 else am.ArmParams().chain)
        n = links_u
        self._q = [_COL[f"q_u{i}"] for i in range(1, n + 1)]
        self._dq_cmd = [_COL[f"dq_cmd_u{i}"] for i in range(1, n + 1)]
        self._dq = [_COL[f"dq_{j}"] for j in joints(links_u)]
        self._det = _COL["det_je_u" if n == 3 else "det_j_u"]
        self._carry: Array | None = None
        self.rows = 0
        self.peak = 0.0
        self.sq_sum = 0.0
        self.dq_max = 0.0
        self.stall = self.mismatch = 0
        self.tip_path = 0.0
        self._errs: list[Array] = []
        self._last_ee: Array | None = None
        self._moving_before = False
        self._t_end = 0.0
        # the settle state of the latest release
        self._recent = np.empty((0, 2))  # (t, |x_b|) of the last LOOKBACK_S and more
        self.release: float | None = None
        self._pending: Array | None = None  # (t, |x|) from t0 − 0.6 while the amp is open
        self._amp = 0.0
        self._thr: float | None = None
        self._last_above: float | None = None

    def add(self, rows: Array) -> None:
        """The next rows of the replay (the caller may reuse the array afterwards)."""
        if self._carry is not None:
            rows = np.concatenate((self._carry, rows))
            self._carry = None
        whole = len(rows) - len(rows) % BLOCK
        for k in range(0, whole, BLOCK):
            self._block(rows[k : k + BLOCK])
        if whole < len(rows):
            self._carry = rows[whole:].copy()

    def finish(self) -> dict[str, float | int | bool | None]:
        if self._carry is not None:
            self._block(self._carry)
            self._carry = None
        if self.rows == 0:
            raise ValueError("no rows: a replay has at least one tick")
        settle: float | None = None
        settled = False
        if self.release is not None:
            if self._thr is None:  # the log ended inside the amplitude's window
                self._close_amplitude(
                    self._pending if self._pending is not None else np.empty((0, 2))
                )
            settle = 0.0 if self._last_above is None else self._last_above - self.release
            # Still above 5 % at the end of the log: it did not settle within the replay.
            settled = bool(self._amp == 0.0 or settle < self._t_end - self.release - 1e-9)
            if not settled:
                settle = None
        err = np.concatenate(self._errs) if self._errs else np.empty(0)
        return {
            "base_peak_m": self.peak,
            "base_rms_m": float(np.sqrt(self.sq_sum / self.rows)),
            "settle_s": settle,
            "settled": settled,
            "last_release_s": self.release,
            "tip_dir_err_p99_deg": float(np.percentile(err, 99)) if len(err) else None,
            "dq_max": self.dq_max,
            "stall_ticks": self.stall,
            "mismatch_ticks": self.mismatch,
            "tip_path_m": self.tip_path,
        }

    def _block(self, b: Array) -> None:
        t, x = b[:, _COL["t"]], b[:, _COL["x_b"]]
        ax = np.abs(x)
        self.rows += len(b)
        self._t_end = float(t[-1])
        self.peak = max(self.peak, float(np.max(ax)))
        self.sq_sum += float(np.sum(x * x))
        self.dq_max = max(self.dq_max, float(np.max(np.abs(b[:, self._dq]))))
        self.stall += int(
            np.count_nonzero((b[:, _COL["stall_u"]] != 0) | (b[:, _COL["stall_l"]] != 0))
        )
        self.mismatch += int(
            np.count_nonzero((b[:, _COL["mismatch_u"]] != 0) | (b[:, _COL["mismatch_l"]] != 0))
        )
        ee = b[:, [_COL["ee_u_x"], _COL["ee_u_y"], _COL["ee_l_x"], _COL["ee_l_y"]]]
        path = ee if self._last_ee is None else np.concatenate((self._last_ee[None], ee))
        d = np.diff(path, axis=0)
        self.tip_path += float(np.sum(np.hypot(d[:, 0], d[:, 1]) + np.hypot(d[:, 2], d[:, 3])))
        self._last_ee = ee[-1].copy()
        self._direction(b)
        self._settle(b, t, ax)

    def _direction(self, b: Array) -> None:
        """The angle between the commanded tip velocity J(q)·θ̇_cmd and what was asked,
        over the ticks the upper arm was commanded and moved."""
        tip = np.einsum(
            "nij,nj->ni", am.chain_jacobian(self.chain, b[:, self._q]), b[:, self._dq_cmd]
        )
        cmd = b[:, [_COL["cmd_u_x"], _COL["cmd_u_y"]]]
        if self.sc_sign:
            det = b[:, self._det]
            cmd = cmd * (b[:, _COL["sigma_u"]] * np.where(det == 0, 1.0, np.sign(det)))[:, None]
        moving = (np.linalg.norm(cmd, axis=1) > 0) & (np.linalg.norm(tip, axis=1) > 1e-12)
        a, c = tip[moving], cmd[moving]
        cos = np.sum(a * c, axis=1) / (np.linalg.norm(a, axis=1) * np.linalg.norm(c, axis=1))
        if len(cos):
            self._errs.append(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))

    def _settle(self, b: Array, t: Array, ax: Array) -> None:
        """The last release (the first tick with no tip command after one) and how long
        |x_b| then stays above 5 % of the vibration at it."""
        moving = (
            np.hypot(b[:, _COL["cmd_u_x"]], b[:, _COL["cmd_u_y"]])
            + np.hypot(b[:, _COL["cmd_l_x"]], b[:, _COL["cmd_l_y"]])
        ) > 0
        before = np.concatenate(([self._moving_before], moving[:-1]))
        ends = np.flatnonzero(before & ~moving)
        self._moving_before = bool(moving[-1])
        tx = np.c_[t, ax]
        if len(ends):  # a new last release: its window opens from what came before
            self.release = float(t[ends[-1]])
            self._thr, self._last_above, self._amp = None, None, 0.0
            self._pending = np.concatenate((self._recent, tx))
            self._pending = self._pending[self._pending[:, 0] >= self.release - LOOKBACK_S]
        elif self._pending is not None:
            self._pending = np.concatenate((self._pending, tx))
        elif self._thr is not None:
            self._above(tx)
        if self._pending is not None and self._pending[-1, 0] >= self.release + AHEAD_S:
            self._close_amplitude(self._pending)
        keep = np.concatenate((self._recent, tx))
        self._recent = keep[keep[:, 0] >= t[-1] - LOOKBACK_S - 0.1]

    def _close_amplitude(self, tx: Array) -> None:
        t0 = self.release
        assert t0 is not None
        win = tx[(tx[:, 0] >= t0 - LOOKBACK_S) & (tx[:, 0] < t0 + AHEAD_S)]
        self._amp = float(np.max(win[:, 1])) if len(win) else 0.0
        self._thr = max(SETTLE_FRAC * self._amp, STILL_M)
        self._pending = None
        self._above(tx)

    def _above(self, tx: Array) -> None:
        assert self._thr is not None and self.release is not None
        hit = tx[(tx[:, 0] >= self.release) & (tx[:, 1] > self._thr), 0]
        if len(hit):
            self._last_above = float(hit[-1])
