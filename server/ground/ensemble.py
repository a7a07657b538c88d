"""The phantom's band (SPEC §12): an ensemble of twins for what the ground cannot know.

A noiseless twin foretells one future; the robot's depends on the gauge's noise
wherever an onboard law feeds it into motion (the redundant arm's self-motion
suppression walks its posture by it), and on parameters the ground knows only to
within a fit's intervals (§14).  Each member is a twin whose gauge draws the §2.4
noise from a seed of its own and, where the model file was fitted (its `result.json`
beside it), whose robot has the model-side parameters drawn within their 95 %
intervals.  The band at a tick is the spread of the members about the phantom there.

With 8 members their widest covers a ninth draw 8 times in 9, less where the spread
has a heavy tail (a reversal at det J_e = 0 that some futures make and others do
not); the band is the larger of their widest and RMS_K times their rms distance,
a prediction interval that covered the robot in ≥ 96 % of frames under the noisy
presets, 30 s and several seeds each (docs/ground-control.md).
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from server.ground.twin import SHOWN, SHOWN_COL, Twin, shown
from server.plant.model_values import set_physical
from server.signals import ROW_COLUMNS

log = logging.getLogger(__name__)

MEMBERS = 8
SEED0 = 1000  # the members' noise seeds: SEED0, SEED0 + 1, …
# the lateness's quantiles the band's members draw from (its tail too: a busy ground's
# pump delivers a few inputs tens of ms late, and those are what the band missed)
LATE_QS = (0.0, 0.05, 0.25, 0.5, 0.75, 0.95, 0.99, 1.0)
FLOOR_MM = 0.01  # what the band's edge is read to (a tip "inside" within this of it)
RMS_K = 3.0  # (2.5 covered vs-lower 92 % on one seed of four; 3.0 ≥ 96 % on every preset tried)
WIDE_MM = 2.0  # past this the page says why the band is wide (SPEC §12)
# the model-side parameters a fit's intervals can spread, and the sensing side's (the
# gauge's and the D/A's: how the robot's signals err against the calibration believed)
SPREAD = ("base.stiffness", "base.damping", "payload.", "friction.", "servo.kv.")
SENSING = ("gauge.gain", "gauge.zero", "dac.gain.")
TICK_TOL_S = 1e-7  # two rows' times within this are one tick (ticks are ≥ 0.1 ms apart)
_SHOWN_IDX = [ROW_COLUMNS.index("t")] + [ROW_COLUMNS.index(n) for n in SHOWN]
_TIPS = [(SHOWN_COL[f"ee_{a}_x"], SHOWN_COL[f"ee_{a}_y"]) for a in "ul"]


def spread_of(
    model_path: Path, names: tuple[str, ...] = SPREAD
) -> dict[str, tuple[float, float, float]]:
    """The fitted parameters (value, lo, hi) of `names` (model-side by default) from the
    fit's `result.json` beside the model file (SPEC §14), those the data determined; {}
    for a file no fit wrote (the shipped models: known exactly to the sim)."""
    path = Path(model_path).with_name("result.json")
    if not path.is_file():
        return {}
    try:
        doc = json.loads(path.read_text())
        out = {
            name: (float(p["value"]), float(p["lo"]), float(p["hi"]))
            for name, p in doc.items()
            if isinstance(p, dict) and p.get("identifiable") and name.startswith(names)
        }
    except (OSError, ValueError, KeyError, TypeError) as exc:
        log.warning("ensemble: %s is not a fit's result (%s): no parameter spread", path, exc)
        return {}
    return {k: v for k, v in out.items() if all(map(math.isfinite, v)) and v[1] <= v[2]}


def _draw(value: float, lo: float, hi: float, rng: np.random.Generator) -> float:
    """A value from a normal whose 95 % interval is (lo, hi), kept inside it."""
    return float(np.clip(rng.normal(value, (hi - lo) / 3.92), lo, hi))


def drawn_model(
    model_path: Path, spread: dict[str, tuple[float, float, float]], rng: np.random.Generator
) -> Any:
    """The model file with each spread parameter drawn from a normal whose 95 % interval
    is the fit's, kept inside it."""
    import mujoco

    spec = mujoco.MjSpec.from_file(str(model_path))
    for name, (value, lo, hi) in spread.items():
        v = _draw(value, lo, hi, rng)
        if set_physical(spec, name, v):
            continue
        if name.startswith("servo.kv.") and value > 0:
            act = spec.actuator(f"servo_{name.rsplit('.', 1)[1]}")
            act.gainprm[0] *= v / value  # (the D/A gain the file folded in stays)
            act.biasprm[2] *= v / value
    return spec.compile()


def drawn_sensing(
    spread: dict[str, tuple[float, float, float]], rng: np.random.Generator, vpm: float
) -> Any:
    """A robot's sensing drawn within the fit's intervals as the sim plays it against
    the fit's own values (plant/sensors.py Sensing): the gauge's gain and zero, each
    D/A's gain; `vpm`, the gauge's volts per metre believed.  None where the fit gave no
    sensing interval."""
    from server.plant.sensors import EXACT

    if not spread:
        return None

    def draw(name: str) -> float | None:
        if name not in spread:
            return None
        return _draw(*spread[name], rng)

    s = EXACT
    gain, zero = draw("gauge.gain"), draw("gauge.zero")
    if gain is not None and vpm > 0:
        s = s._replace(gauge_gain=gain / vpm)
    if zero is not None and vpm > 0:
        s = s._replace(gauge_zero=(zero - spread["gauge.zero"][0]) / vpm)
    dac = list(s.dac_gain)
    for slot, j in ((0, "u1"), (1, "u2"), (3, "l1"), (4, "l2")):
        g = draw(f"dac.gain.{j}")
        if g is not None and spread[f"dac.gain.{j}"][0] > 0:
            dac[slot] = g / spread[f"dac.gain.{j}"][0]
    return s._replace(dac_gain=tuple(dac))


def believed_calibration(model_path: Path) -> Any:
    """The I/O box's calibration the host believes with this model file: the fit's
    calibration.toml beside it, else the shipped one."""
    from server.plant.calibration import DEFAULT_CALIBRATION, load_calibration

    beside = Path(model_path).with_name("calibration.toml")
    return load_calibration(beside if beside.is_file() else DEFAULT_CALIBRATION)


class Ensemble:
    """The members, run beside the phantom's twin in its worker: each re-synced in turn
    from a confirmed state (`resync`), all carried on with the twin (`carry`)."""

    def __init__(
        self, model_path: Path, dt: float, config: dict[str, Any], members: int = MEMBERS
    ) -> None:
        self.spread = spread_of(model_path)
        self.sensing = spread_of(model_path, SENSING)
        vpm = believed_calibration(model_path).strain.volts_per_metre
        rng = np.random.default_rng(SEED0)
        sense = np.random.default_rng(SEED0 + 1)  # (the model-side draws as they were)
        self.members = [
            Twin(
                model_path,
                dt,
                config,
                seed=SEED0 + i,
                truth=drawn_model(model_path, self.spread, rng) if self.spread else None,
                sensing=drawn_sensing(self.sensing, sense, vpm),
            )
            for i in range(members)
        ]
        self.synced = [False] * members
        self._next = 0

    def resync(
        self,
        row: np.ndarray,
        pre: np.ndarray,
        version: int,
        doc: dict[str, Any] | None,
        track: tuple[np.ndarray, ...],
        to_k: int,
        switches: Sequence[tuple[int, int, dict[str, Any]]] = (),
    ) -> np.ndarray:
        """The next member in turn set to a confirmed state and run to `to_k` (where the
        twin is) on the command track from there: its rows."""
        i = self._next
        self._next = (i + 1) % len(self.members)
        m = self.members[i]
        m.sync(row, pre, version, doc)
        rows = m.run(*track, max(to_k - m.k, 0), switches)
        self.synced[i] = True
        return rows

    def carry(
        self,
        track: tuple[np.ndarray, ...],
        k0: int,
        to_k: int,
        switches: Sequence[tuple[int, int, dict[str, Any]]] = (),
    ) -> list[Any]:
        """Each synced member carried on to `to_k` on a track that starts at tick `k0`:
        their shown rows.  One behind the track's start is out until re-synced; one
        ahead (the phantom's end moves back a tick as its clock estimate jitters) waits."""
        out = []
        for i, m in enumerate(self.members):
            if not self.synced[i]:
                continue
            if m.k < k0:
                self.synced[i] = False
                continue
            k = m.k
            if to_k > k:
                out.append(shown(m.run(*track, to_k - k, switches), k))
        return out

    def forget(self) -> None:
        self.synced = [False] * len(self.members)

    def preview_band(
        self,
        row: np.ndarray,
        pre: np.ndarray,
        doc: dict[str, Any],
        track: tuple[np.ndarray, ...],
        n: int,
    ) -> Any:
        """For a plan's preview (twin.py `preview`): every member run the plan from the
        confirmed state under its modes; the band at the ticks asked.  The members are
        then out of the live band until each is re-synced."""
        ran = []
        for m in self.members:
            m.sync(row, pre, 0, doc)
            ran.append(m.run(*track, n))
        self.forget()

        def band_of(pick: np.ndarray, phantom: np.ndarray) -> np.ndarray:
            return band(phantom, [r[np.ix_(pick, _SHOWN_IDX)] for r in ran])

        return band_of


def band(phantom: np.ndarray, members: Sequence[np.ndarray]) -> np.ndarray:
    """For each of the phantom's shown rows (t, then SHOWN), the band there (m): the tip's
    radius about the phantom (the farther arm) and x_b's half-width; NaN where fewer
    than two members ran that tick."""
    n = len(phantom)
    tip = np.full((len(members), n), np.nan)
    xb = np.full((len(members), n), np.nan)
    t = phantom[:, 0]
    for j, rows in enumerate(members):
        # (the same session tick; its float differs in the last bits between runs that
        # started at other ticks)
        i = np.searchsorted(rows[:, 0], t - TICK_TOL_S)
        ok = i < len(rows)
        ok[ok] = np.abs(rows[i[ok], 0] - t[ok]) < TICK_TOL_S
        if not ok.any():
            continue
        r, p = rows[i[ok]], phantom[ok]
        tip[j, ok] = np.max(
            [np.hypot(r[:, x] - p[:, x], r[:, y] - p[:, y]) for x, y in _TIPS], axis=0
        )
        xb[j, ok] = r[:, SHOWN_COL["x_b"]] - p[:, SHOWN_COL["x_b"]]
    out = np.full((n, 2), np.nan)
    enough = np.sum(np.isfinite(tip), axis=0) >= 2
    if enough.any():
        for c, d in enumerate((tip[:, enough], np.abs(xb[:, enough]))):
            widest = np.nanmax(d, axis=0)
            rms = np.sqrt(np.nanmean(d**2, axis=0))
            out[enough, c] = np.maximum(widest, RMS_K * rms)
    return out


class Predictor:
    """The phantom's twin and its ensemble, asked as the phantom asks (ground/predict.py
    `Phantom.ask`): ("sync", row, pre, version, doc) → the twin's tick; ("confirms",
    row) → bool; ("run", times, cmds, halts, n, switches) → (the shown rows with the
    band's two columns, the twin's CPU s, the ensemble's); ("member", row, pre,
    version, doc, times, cmds, halts, switches) → the CPU s of re-syncing the next
    member to where the twin is, and how many members are then out of the band."""

    def __init__(
        self, model_path: Path, dt: float, config: dict[str, Any], members: int = MEMBERS
    ) -> None:
        self.twin = Twin(model_path, dt, config)
        self.ensemble = Ensemble(model_path, dt, config, members)
        self._rng = np.random.default_rng(SEED0)

    def _late(self, times: np.ndarray, q: Sequence[float] = ()) -> np.ndarray:
        """The members' track: each input taken as late as the uplink's were, about the
        phantom's guess (`q`: the lateness's quantiles about it at LATE_QS, s, tail
        included); the first row is the run's start and stays."""
        if len(q) != len(LATE_QS) or q[-1] <= q[0] or len(times) < 2:
            return times
        out = times.copy()
        out[1:] += np.interp(self._rng.uniform(0.0, 1.0, len(times) - 1), LATE_QS, q)
        out[1:] = np.maximum(out[1:], times[0])
        return np.maximum.accumulate(out)

    def ask(self, kind: str, *args: Any) -> Any:
        if kind == "sync":
            self.twin.sync(*args)
            return self.twin.k
        if kind == "confirms":
            return self.twin.confirms(*args)
        if kind == "member":
            c0 = time.thread_time()
            row, pre, version, doc, times, cmds, halts, switches, *late = args
            track = (self._late(times, *late), cmds, halts)
            self.ensemble.resync(row, pre, version, doc, track, self.twin.k, switches)
            return time.thread_time() - c0, self.ensemble.synced.count(False)
        if kind != "run":
            raise ValueError(f"the predictor has no {kind!r}")
        times, cmds, halts, n, *rest = args
        switches = rest[0] if rest else ()
        c0 = time.thread_time()
        k0 = self.twin.k
        rows = shown(self.twin.run(times, cmds, halts, n, switches), k0)
        c1 = time.thread_time()
        track = (self._late(times, *rest[1:]), cmds, halts)
        ran = self.ensemble.carry(track, k0, self.twin.k, switches)
        out = np.hstack([rows, band(rows, ran)])
        return out, c1 - c0, time.thread_time() - c1
