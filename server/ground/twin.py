"""The ground's copy of the robot (SPEC §12): a noiseless sim of the model file and
the controllers, set to a confirmed state and run ahead by the same compiled tick the
loop runs; the phantom's columns of its rows; a plan's preview run on it."""

from __future__ import annotations

import json
import math
from collections import deque
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from server.control.config import ControlConfig
from server.signals import ROW_COLUMNS

_C = {name: i for i, name in enumerate(ROW_COLUMNS)}
# What the phantom is (SPEC §12 `predicted`): the joints, the tips and the base.
SHOWN = ("q_u1", "q_u2", "q_u3", "q_l1", "q_l2", "ee_u_x", "ee_u_y", "ee_l_x", "ee_l_y", "x_b")
SHOWN_COL = {name: 1 + i for i, name in enumerate(SHOWN)}  # (a shown row: t, then SHOWN)
_SHOWN_IDX = [_C["t"]] + [_C[n] for n in SHOWN]
EVERY = 5  # the phantom's path is kept every 5 ticks (5 ms): the error is read off it
# The columns a noiseless twin gives to the last bit where nothing feeds the gauge back
# (the gauge's noise reaches only these otherwise: tests/ground/test_twin.py).
NOISY = ("defl_meas", "xb_est", "dxb_est")
_EXACT = [i for i, name in enumerate(ROW_COLUMNS) if name not in NOISY]
TRAIL_MAX = 70_000  # rows kept for `confirms`: a round trip of 60 s and some (~27 MB)


class Twin:
    """The ground's copy of the robot: a noiseless sim of the model file and the
    controllers, set to a confirmed state and run ahead by the compiled tick."""

    def __init__(
        self,
        model_path: Path,
        dt: float,
        config: dict[str, Any],
        seed: int | None = None,
        truth: Any = None,
        sensing: Any = None,
    ) -> None:
        """`seed`: a member of the phantom's ensemble (ground/ensemble.py), whose gauge
        draws the §2.4 noise from it; `truth`: its MjModel where the robot it plays is
        not the file (parameters drawn within a fit's intervals), `sensing` its gauge's
        and D/A's errors so drawn (plant/sensors.py Sensing).  The controllers always
        run the file, as the robot's do."""
        from server.control.modelcheck import analytic_model
        from server.plant.sim import SimConfig, SimPlant, load_model

        noisy = seed is not None
        sim = SimConfig(model_path=model_path, control_dt=dt, sensor_noise=noisy, seed=seed or 0)
        self.plant = SimPlant(sim, truth, sensing)
        self.plant.activate()
        self.model = analytic_model(self.plant.model if truth is None else load_model(model_path))
        self.keeps_trail = not noisy  # (a member is never asked `confirms`)
        self.dt = dt
        self.k = 0  # the session tick the twin runs next
        self.version = 0  # the mode version in force in the twin (as the loop numbers them)
        self._base = config  # the modes it was made with (before any noted version)
        self._configs: dict[str, ControlConfig] = {}
        self._in_force = config
        from server.control.controller import Controller

        self.ctrl = Controller(self._config(config), self.dt, self.model)
        # the rows run since the last sync, (first tick, rows), oldest first: what the
        # twin foretold for each tick, for `confirms`
        self._trail: deque[tuple[int, np.ndarray]] = deque()
        # the modes it ran under since then let the gauge's noise feed back (an arm
        # suppresses: the observer drives it), so its rows can agree while its state does not
        self._fed_back = feeds_back(self.ctrl.cfg)

    def _config(self, doc: dict[str, Any]) -> ControlConfig:
        key = json.dumps(doc, sort_keys=True)
        if key not in self._configs:
            self._configs[key] = ControlConfig.model_validate(doc)
        return self._configs[key]

    def _reconfigure(self, doc: dict[str, Any]) -> None:
        """New modes as the loop takes them (control/loop.py `modes`): the controllers
        start afresh, the command does not jump (even for the same document again)."""
        self.ctrl.reconfigure(self._config(doc))
        self._in_force = doc
        self._fed_back = self._fed_back or feeds_back(self.ctrl.cfg)

    def sync(
        self, row: np.ndarray, pre: np.ndarray, version: int = 0, doc: dict[str, Any] | None = None
    ) -> None:
        """The plant as the row has it (the truth on the sim, the measurement on
        hardware: at the start of its tick); the controllers and the sensor filters as
        they were before it (`pre`, as the loop publishes it: N_STATE floats, then the
        plant's SENSOR_STATE, NaN where it has no such filter), under the modes in
        force there (`version`, its document; None: those the twin was made with)."""
        from server.control.config import N_STATE
        from server.plant.sensors import ENC_STATE

        slots = ("u1", "u2", "u3", "l1", "l2")
        sens, gauge = pre[N_STATE:], pre[N_STATE + ENC_STATE]
        q, dq = [row[_C[f"q_{j}"]] for j in slots], [row[_C[f"dq_{j}"]] for j in slots]
        enc = sens[:ENC_STATE] if np.isfinite(sens[:ENC_STATE]).all() else None
        gauge = float(gauge if math.isfinite(gauge) else row[_C["defl_meas"]])
        self.plant.set_state(row[_C["x_b"]], row[_C["dx_b"]], q, dq, enc, gauge)
        doc = self._base if doc is None else doc
        if doc != self._in_force:  # (its state is set below)
            self._reconfigure(doc)
        self.ctrl.s[:] = pre[:N_STATE]
        self.version = version
        self.k = round(row[_C["t"]] / self.dt)
        self._trail.clear()
        self._fed_back = feeds_back(self.ctrl.cfg)

    def confirms(self, row: np.ndarray) -> bool:
        """Whether the twin's own row for the row's tick is the row, to the last bit in
        every column but the gauge's noise (NaN equal to NaN), where nothing it ran
        under since its sync fed that noise back (no arm suppressed, no travel home,
        whose quiet check reads the observer).  Then its state is the row's in all that
        moves the arms: a re-sync from there gives the rows it has.  Rows before the
        row's tick are let go (confirmed states come in order)."""
        k = round(row[_C["t"]] / self.dt)
        while self._trail and self._trail[0][0] + len(self._trail[0][1]) <= k:
            self._trail.popleft()
        if self._fed_back or row[_C["homing"]] or not self._trail or k < self._trail[0][0]:
            return False
        k0, rows = self._trail[0]
        own = rows[k - k0]
        return bool(np.array_equal(own[_EXACT], row[_EXACT], equal_nan=True))

    def run(
        self,
        times: np.ndarray,
        cmds: np.ndarray,
        halts: np.ndarray,
        n: int,
        switches: Sequence[tuple[int, int, dict[str, Any]]] = (),
    ) -> np.ndarray:
        """n ticks from the twin's tick on; the rows (all §8.2 columns).  `switches`:
        mode sets on their way up, (the tick they land at, version, document): each
        newer than the twin's is taken before its tick, as the loop does."""
        from server.control.tick import run_ticks

        out = np.zeros((n, len(ROW_COLUMNS)))
        k0, done = self.k, 0
        for k_at, version, doc in sorted(switches, key=lambda w: (w[0], w[1])):
            if version <= self.version:
                continue
            at = min(max(k_at - k0, done), n)
            if at == n:
                break  # (it lands after this run: a later one takes it)
            if at > done:
                run_ticks(self.plant, self.ctrl, times, cmds, halts, out[done:at], k0 + done)
                done = at
            self._reconfigure(doc)
            self.version = version
        if n > done:
            run_ticks(self.plant, self.ctrl, times, cmds, halts, out[done:], k0 + done)
        self.k = k0 + n
        if n and self.keeps_trail:
            self._trail.append((k0, out))
            while sum(len(r) for _, r in self._trail) > TRAIL_MAX:
                self._trail.popleft()  # (a twin nobody asks: a preview's, a long carry-on)
        return out


def feeds_back(cfg: ControlConfig) -> bool:
    """Whether the gauge (its noise, which the twin's has not) reaches the arms' command
    under these modes: through an arm that suppresses the base's vibration."""
    return cfg.upper.suppresses() or cfg.lower.suppresses()


def shown(rows: np.ndarray, k0: int = 0) -> np.ndarray:
    """The phantom's columns (t, then SHOWN) of the rows of every EVERY-th session tick
    and the last; `k0`: the first row's tick (the path then samples the same ticks
    however the runs were cut)."""
    if not len(rows):
        return np.zeros((0, 1 + len(SHOWN)))
    pick = list(range((EVERY - 1 - k0) % EVERY, len(rows), EVERY))
    if not pick or pick[-1] != len(rows) - 1:
        pick.append(len(rows) - 1)
    return rows[np.ix_(pick, _SHOWN_IDX)]


# -- preview, then commit (SPEC §12): a plan's path and what it meets ---------------------

_PLAN_COLS = [_C[n] for n in ("t", "ee_u_x", "ee_u_y", "ee_l_x", "ee_l_y", "limit_flags", "x_b")]
_LIMITS = {1: "speed", 2: "acceleration", 4: "position", 8: "direction", 16: "non-finite"}


def preview(
    twin: Twin,
    row: np.ndarray,
    pre: np.ndarray,
    times: np.ndarray,
    cmds: np.ndarray,
    halts: np.ndarray,
    n: int,
    every: int,
    band_of: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
    wide_m: float = math.inf,
) -> dict[str, Any]:
    """A plan run on the twin from a confirmed state: its path every `every` ticks
    (t from the plan's start, ee_u_x, ee_u_y, ee_l_x, ee_l_y, the limits that acted
    since the row before, x_b, and the band's tip radius, m: NaN without `band_of`)
    and every singularity passed, stall and limit met, and each stretch where the
    band is wider than `wide_m` ("uncertain").  `band_of(pick, shown rows)`: the
    band's (tip, x_b) at those ticks of the plan (ground/ensemble.py)."""
    twin.sync(row, pre)
    t0 = float(row[_C["t"]])
    rows = twin.run(times, cmds, halts, n)
    flags = rows[:, _C["limit_flags"]].astype(np.int64)
    pick = np.arange(0, n, every)
    path = np.full((len(pick), len(_PLAN_COLS) + 1), np.nan)
    path[:, : len(_PLAN_COLS)] = rows[np.ix_(pick, _PLAN_COLS)]
    if band_of is not None and len(pick):
        path[:, -1] = band_of(pick, rows[np.ix_(pick, _SHOWN_IDX)])[:, 0]
    path[:, 0] -= t0
    # the limits of the ticks each path row stands for (an OR over them)
    path[:, 5] = [np.bitwise_or.reduce(flags[i : i + every]) for i in pick]
    events: list[dict[str, Any]] = []

    def runs(mask: np.ndarray) -> list[int]:
        edge = np.flatnonzero(np.diff(mask.astype(np.int8), prepend=0) == 1)
        return edge.tolist()

    for arm in ("u", "l"):
        for i in runs(rows[:, _C[f"stall_{arm}"]] > 0):
            events.append({"t": rows[i, 0] - t0, "kind": "stall", "arm": arm})
        sig = rows[:, _C[f"sigma_{arm}"]]
        driven = np.hypot(rows[:, _C[f"cmd_{arm}_x"]], rows[:, _C[f"cmd_{arm}_y"]]) > 0.0
        for i in np.flatnonzero(np.diff(np.sign(sig)) != 0).tolist():
            if driven[i + 1]:  # (an arm held still at a stretched home flips on round-off)
                events.append({"t": rows[i + 1, 0] - t0, "kind": "singularity", "arm": arm})
    for bit, name in _LIMITS.items():
        for i in runs((flags & bit) > 0):
            events.append({"t": rows[i, 0] - t0, "kind": "limit", "what": name})
    wide = np.nan_to_num(path[:, -1]) > wide_m
    for i in runs(wide):
        j = i + int(np.argmin(wide[i:])) if not wide[i:].all() else len(wide)
        until, peak = float(path[j - 1, 0]), float(np.max(path[i:j, -1])) * 1e3
        events.append(
            {
                "t": path[i, 0],
                "kind": "uncertain",
                "until": round(until, 3),
                "band_mm": round(peak, 2),
            }
        )
    events.sort(key=lambda e: e["t"])
    x_b = rows[:, _C["x_b"]]
    return {
        "path": path,
        "events": [{**e, "t": round(float(e["t"]), 3)} for e in events],
        "x_b_peak_mm": float(np.max(np.abs(x_b)) * 1e3) if n else 0.0,
    }
