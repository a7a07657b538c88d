"""The fit watched live (SPEC §14): every 0.1 s of arriving ticks held against the
believed model's prediction over the same 0.1 s, driven by the commands that were
sent.  What the sensors cannot tell at the window's start (the base's deflection and
speed, the joints' speeds) is taken as the best fit of the model's own free responses,
so what is left is what the model cannot explain.  A residual per signal over 10 s;
above a threshold (3 x the sensor's noise) the model no longer fits the robot."""

from __future__ import annotations

import math
import threading
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
from numpy.typing import NDArray

from server.plant.sensors import SensorParams
from server.plant.sim import links_of
from server.recording.store import I_CMD_LAG
from server.signals import ROW_COLUMNS, joints

WINDOW = 100  # ticks: the 0.1 s prediction
KEEP_S = 10.0  # the residual's span
FACTOR = 3.0  # x the sensor's noise (SPEC §14's default)
CLEAR = 2.0  # ... and the notice ends below this (no flicker at the threshold)
_I = {c: i for i, c in enumerate(ROW_COLUMNS)}


class FitWatch:
    """Fed every block of rows (a recorder listener); `status()` from any thread;
    `on_change(raised, text)` when the verdict turns."""

    def __init__(
        self,
        model_path: Path,
        dt: float,
        on_change: Callable[[bool, str], None] | None = None,
        lag: int = 0,
    ) -> None:
        self.model = mujoco.MjModel.from_xml_path(str(model_path))
        self.dt = dt
        self.lag = lag  # ticks from a row's read to the step its command drives (the plant's)
        self.data = mujoco.MjData(self.model)
        self.joints = joints(links_of(self.model))  # (the model's: u3 on the redundant arm)
        self.signals = ("x_b", *(f"q_{j}" for j in self.joints))
        self._enc = [_I[f"q_{j}"] for j in self.joints]
        self._cmd = [_I[f"dq_cmd_{j}"] for j in self.joints]
        n = len(self.joints)
        sp = SensorParams.from_model(self.model)
        self.alpha = 1.0 - math.exp(-2.0 * math.pi * sp.strain_filter_hz * dt)
        self.quantum = sp.encoder_quantum
        # the sensors' noise (SPEC §2.4): the gauge's sigma, one encoder count
        self.noise = np.array([sp.strain_noise_sigma, *([self.quantum] * n)])
        filtered = sp.strain_noise_sigma * math.sqrt(self.alpha / (2 - self.alpha))
        self._weight = 1.0 / np.array([filtered, *([self.quantum / math.sqrt(12)] * n)])
        self.on_change = on_change
        self._rows: list[NDArray[np.float64]] = []
        self._held = 0
        self._sq: deque[NDArray[np.float64]] = deque(maxlen=round(KEEP_S / (WINDOW * dt)))
        self.raised = False
        self.windows = 0
        self._lock = threading.Lock()
        self._nstate = mujoco.mj_stateSize(self.model, mujoco.mjtState.mjSTATE_FULLPHYSICS)

    def feed(self, _rec: str, rows: NDArray[np.float64]) -> None:
        self._rows.append(rows)
        self._held += len(rows)
        need = WINDOW + 1 + self.lag  # (and the commands the window's first steps took)
        if self._held < need:
            return
        block = np.concatenate(self._rows)
        k = 0
        while len(block) - k >= need:
            self._window(block[k + self.lag : k + need], block[k : k + WINDOW])
            k += WINDOW
        self._rows, self._held = [block[k:]], len(block) - k

    def reset(self) -> None:
        """A new model or session: what was held no longer applies."""
        with self._lock:
            self._rows, self._held = [], 0
            self._sq.clear()

    # -- one window ---------------------------------------------------------------------

    def _rollouts(self, w: NDArray[np.float64], driven: NDArray[np.float64]) -> NDArray[np.float64]:
        """The model over the window from the encoders' angles at rest, then each free
        response: a unit base deflection, base speed and each joint's speed; `driven`,
        the rows whose commands drove its steps."""
        from mujoco import rollout

        m, n = self.model, len(self.joints)
        q0 = np.round(w[0, self._enc] / self.quantum) * self.quantum
        cmd = driven[:, self._cmd]
        base = np.zeros(self._nstate)
        base[2 : 2 + n] = q0  # time, x_b, the joints
        states = np.tile(base, (3 + n, 1))
        states[1, 1] += 1e-3
        states[2, 1 + m.nq] += 1e-2
        for j in range(n):
            states[3 + j, 2 + m.nq + j] += 1e-2
        ctrl = np.tile(cmd, (3 + n, 1, 1))
        out, _ = rollout.rollout(m, self.data, states, ctrl)
        return out  # (3 + n, WINDOW, nstate)

    def _fresh(self, w: NDArray[np.float64]) -> NDArray[np.bool_]:
        """Which rows read a fresh status: through the I/O box a lost one is ridden through
        by holding the last reading (io_cmd_lag NaN), which would tell the watch the
        robot had stood still for a tick.  On the sim every reading is fresh."""
        if self.lag == 0 or w.shape[1] <= I_CMD_LAG:
            return np.ones(len(w), dtype=bool)
        return np.isfinite(w[:, I_CMD_LAG])

    def _window(self, w: NDArray[np.float64], driven: NDArray[np.float64]) -> None:
        fresh = self._fresh(w)
        if not fresh[0]:  # (its rollout would start from the tick before's reading)
            return
        keep = np.repeat(fresh[1:], 1 + len(self.joints))
        out = self._rollouts(w, driven)
        defl0 = w[0, _I["defl_meas"]]
        a, n = self.alpha, len(self.joints)

        def seen(states: NDArray[np.float64], y0: float) -> NDArray[np.float64]:
            x = states[:, 1]
            y = _low_pass(x, a, y0)
            return np.column_stack([y, states[:, 2 : 2 + n]])  # (WINDOW, 1 + n)

        forced = seen(out[0], 0.0)
        basis = [seen(out[i], 0.0) - forced for i in range(1, len(out))]
        # the gauge's filter starts where it read; its free decay is part of the fit
        settle = (1.0 - a) ** np.arange(1, WINDOW + 1) * defl0
        enc = np.round(w[1:, self._enc] / self.quantum) * self.quantum
        meas = np.column_stack([w[1:, _I["defl_meas"]], enc])  # (a sim logs the true angle)
        target = (meas - forced) * self._weight
        target[:, 0] -= settle * self._weight[0]
        design = np.column_stack([(b * self._weight).ravel() for b in basis])
        coef, *_ = np.linalg.lstsq(design[keep], target.ravel()[keep], rcond=None)
        left = (target.ravel() - design @ coef).reshape(WINDOW, 1 + n) / self._weight
        with self._lock:
            self._sq.append(np.mean(left[fresh[1:]] ** 2, axis=0))
            self.windows += 1
        self._judge()

    def residual(self) -> NDArray[np.float64] | None:
        with self._lock:
            if len(self._sq) < (self._sq.maxlen or 1) // 2:  # half the span first
                return None
            return np.sqrt(np.mean(np.array(self._sq), axis=0))

    def _judge(self) -> None:
        r = self.residual()
        if r is None:
            return
        ratio = r / self.noise
        worst = int(np.argmax(ratio))
        if not self.raised and ratio[worst] > FACTOR:
            self.raised = True
            if self.on_change:
                self.on_change(True, self.text(r, worst))
        elif self.raised and np.all(ratio < CLEAR):
            self.raised = False
            if self.on_change:
                self.on_change(False, "the model fits the robot again")

    def text(self, r: NDArray[np.float64], i: int) -> str:
        ratio = r[i] / self.noise[i]
        if i == 0:
            what = f"x_b residual {r[0] * 1e6:.0f} µm, {ratio:.1f} × the gauge's noise"
        else:
            count = f"{ratio:.1f} × an encoder count"
            what = f"{self.signals[i]} residual {r[i] * 1e6:.0f} µrad, {count}"
        return f"the model no longer fits the robot: {what} — calibrate"

    def status(self) -> dict[str, Any]:
        r = self.residual()
        return {
            "raised": self.raised,
            "windows": self.windows,
            "residual": None
            if r is None
            else dict(zip(self.signals, (float(x) for x in r), strict=True)),
            "threshold": dict(
                zip(self.signals, (float(x) for x in FACTOR * self.noise), strict=True)
            ),
        }


def _low_pass(x: NDArray[np.float64], a: float, y0: float) -> NDArray[np.float64]:
    """The gauge's first-order filter, y[k] = a x[k] + (1 - a) y[k-1] from y0 (a window
    of ticks: scipy.signal's import alone cost the console's start-up seconds)."""
    y = np.empty_like(x)
    prev = y0
    for k, v in enumerate(x.tolist()):
        prev = a * v + (1.0 - a) * prev
        y[k] = prev
    return y
