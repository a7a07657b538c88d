"""Identification on MuJoCo's own toolbox (`mujoco.sysid`, SPEC §14): the recorded servo
commands drive the believed model, its base deflection through the gauge and its joint
angles are held against what the encoders and gauge recorded, and Levenberg-Marquardt
(`mujoco.minimize`) moves the named parameters.  Residuals are in units of each
sensor's noise, so the toolbox's intervals are the fit's statistics."""

from __future__ import annotations

import io
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
from scipy.optimize import OptimizeResult
from scipy.signal import lfilter

from server.identify.data import EDGE, UNSAID, Measured, base_at, rates_at, segment_spans
from server.identify.intervals import half_widths, holds
from server.identify.params import PARAMS, IdentifyError, apply_to_spec, joint_of
from server.plant.calibration import Calibration
from server.plant.sensors import SensorParams

log = logging.getLogger("trep.identify")

FIT_HZ = 100.0  # the residual's rate: the base rings at ~2 Hz, the servos settle in 10 ms
UNIDENTIFIABLE = 0.5  # an interval wider than ±50 % of the value (SPEC §14)
MAX_ITER = 40
STALL = 1e-4  # a relative fall of the cost below this ends the fit
# Trial steps in a row that lower nothing (each a full rollout): mujoco.minimize raises
# its regulariser 1.26-fold a try up to 1e8, so at the fit's noise floor it tried ~150
# (52 of a 78 s fit on a 60 s run); 20 is a hundredfold, where no step is left to take.
MAX_TRIALS = 20


class _StalledError(Exception):
    """Raised from the optimiser's callback to end the fit where it stalls."""


SEGMENT_S = 6.0  # > 2 decay times of the base (2.3 s), short of the servos' drift


@dataclass
class Fitted:
    params: dict[str, dict[str, Any]]
    residual_before: dict[str, float]
    residual_after: dict[str, float]
    scale: str  # what fixed the common scale of K_b, H_b and the gauge gain
    iterations: int
    seconds: float
    values: dict[str, float] = field(default_factory=dict)  # what goes into the files
    # the toolbox's objects, for its report
    parts: dict[str, Any] = field(default_factory=dict, repr=False)

    def as_json(self) -> dict[str, Any]:
        return {
            **self.params,
            "residual_before": self.residual_before,
            "residual_after": self.residual_after,
            "scale": self.scale,
            "iterations": self.iterations,
            "seconds": round(self.seconds, 2),
        }


class Problem:
    """The believed model (with a gauge and four encoders as sensors), the recordings
    as the toolbox's sequences, and the residual in noise units."""

    def __init__(self, model_path: Path, cal: Calibration, records: list[Measured]) -> None:
        from mujoco import sysid

        self.sysid = sysid
        self.cal = cal
        self.joints = records[0].joints
        if any(r.joints != self.joints for r in records):
            raise IdentifyError("the recordings are of different arms: identify each model apart")
        self.signals = ("defl_meas", *(f"q_{j}" for j in self.joints))

        def refuse(why: str) -> IdentifyError:
            return IdentifyError(f"model {model_path} does not compile for identification: {why}")

        try:
            spec = mujoco.MjSpec.from_file(str(model_path))
        except ValueError as exc:
            raise refuse(" ".join(str(exc).split())) from None
        # One check of the arm: the base and each joint recorded in the model, no other.
        want = ["x_b", *(f"q_{j}" for j in self.joints)]
        have = [j.name for j in spec.joints]
        missing = [n.removeprefix("q_") for n in want if n not in have]
        extra = [n.removeprefix("q_") for n in have if n not in want]
        if missing or extra:
            what = f"no joint {missing[0]}" if missing else f"a joint {extra[0]} it lacks"
            raise IdentifyError(
                f"{records[0].name} is of an arm with joints {' '.join(self.joints)}; the "
                f"model {model_path.name} has {what}: give the model it was recorded on "
                "(--model)"
            )
        spec.add_sensor(
            name="gauge",
            type=mujoco.mjtSensor.mjSENS_JOINTPOS,
            objname="x_b",
            objtype=mujoco.mjtObj.mjOBJ_JOINT,
        )
        for j in self.joints:
            spec.add_sensor(
                name=f"enc_{j}",
                type=mujoco.mjtSensor.mjSENS_JOINTPOS,
                objname=f"q_{j}",
                objtype=mujoco.mjtObj.mjOBJ_JOINT,
            )
        try:
            model = spec.compile()
        except (ValueError, RuntimeError, KeyError) as exc:
            raise refuse(" ".join(str(exc).split())) from None
        if abs(model.opt.timestep - records[0].dt) > 1e-9:
            raise IdentifyError(
                f"{records[0].name} was recorded at {records[0].dt} s a tick; "
                f"the model steps at {model.opt.timestep} s"
            )
        self.spec, self.model = spec, model
        sp = SensorParams.from_model(model)
        adc_q = 2 * sp.strain_range / 2**sp.strain_adc_bits
        enc_q = 2 * math.pi / sp.encoder_counts_per_rev
        self.quantum = enc_q
        self.alpha = 1.0 - math.exp(-2.0 * math.pi * sp.strain_filter_hz * records[0].dt)
        # (y[n] = a x[n] + (1 - a) y[n-1] follows a ramp (1 - a) / a ticks behind)
        self.lag = (1.0 - self.alpha) / self.alpha * records[0].dt
        filtered = sp.strain_noise_sigma * math.sqrt(self.alpha / (2.0 - self.alpha))
        self.sigma = np.array(
            [
                math.hypot(filtered, adc_q / math.sqrt(12)),
                *([enc_q / math.sqrt(12)] * len(self.joints)),
            ]
        )
        self.records = records
        # Segments, each started from what the sensors said then (multiple shooting): an
        # open-loop rollout of a whole run would drift with any friction or servo error
        # until that drift, not the dynamics, is what the fit sees.
        self.segments: list[tuple[int, np.ndarray, np.ndarray]] = []  # (start, picks, base0)
        seqs = []
        for rec in records:
            every = max(round(1.0 / (FIT_HZ * rec.dt)), 1)
            n_seg = max(round(SEGMENT_S / rec.dt), 2 * every)
            # The encoders read the lattice: a sim's log holds the true angle.
            q = np.round(rec.q / enc_q) * enc_q
            applied = rec.applied
            spans = segment_spans(rec, n_seg, EDGE)
            starts = [k0 for k0, _k1 in spans]
            inits, controls, sensors = [], [], []
            for k0, k1 in spans:
                pick = np.arange(k0 + every, k1, every)
                meas = np.column_stack([rec.defl[pick], q[pick]])
                sensors.append(sysid.TimeSeries.from_names(rec.t[pick], meas, model))
                qpos = np.array([0.0, *q[k0]])
                qvel = np.array([0.0, *rates_at(rec.t, q, k0)])
                inits.append(sysid.create_initial_state(model, qpos, qvel, np.zeros(model.na)))
                controls.append(sysid.TimeSeries(rec.t[k0:k1], applied[k0:k1]))
                self.segments.append((k0, pick, base_at(rec, k0)))
            seqs.append(
                sysid.ModelSequences(
                    Path(rec.name).name,
                    spec,
                    [f"{rec.t[k]:.0f} s" for k in starts],
                    inits,
                    controls,
                    sensors,
                )
            )
        if not self.segments:
            raise IdentifyError(
                f"the I/O box said nothing of a stretch of {UNSAID} ticks or more in every "
                f"{SEGMENT_S / 2:g} s of the recordings (io_cmd_lag empty): which commands "
                "drove the arms there is not known; record again on a host that keeps its "
                "beat (docs/hardware-protocol.md)"
            )
        self.by_sensors = {
            id(tr.sensordata): i
            for i, tr in enumerate(tr for sq in seqs for tr in sq.measured_rollout)
        }
        self.by_init = {
            id(tr.initial_state): i
            for i, tr in enumerate(tr for sq in seqs for tr in sq.measured_rollout)
        }
        self.nq = model.nq
        self.seqs = seqs

    # -- the toolbox's callbacks --------------------------------------------------------

    def build(self, params: Any, spec: mujoco.MjSpec) -> mujoco.MjModel:
        s = spec.copy()
        values = {n: float(params[n].value[0]) for n in params.parameters if not PARAMS[n].sensing}
        apply_to_spec(s, values, self.cal)
        return s.compile()

    def _gauge(self, params: Any) -> tuple[float, float]:
        s = self.cal.strain
        gain = float(params["gauge.gain"].value[0]) if "gauge.gain" in params else s.volts_per_metre
        zero = float(params["gauge.zero"].value[0]) if "gauge.zero" in params else s.zero_volts
        return gain, zero

    def _base0(self, params: Any, seg: int) -> tuple[float, float, float]:
        """A segment's start as these parameters read the gauge (x = (V - zero) / gain):
        the amplifier's output then, and the base's deflection and speed, which its
        first-order filter shows `lag` s late (1.1 ms at 100 Hz)."""
        s = self.cal.strain
        gain, zero = self._gauge(params)
        y, dy, ddy = self.segments[seg][2]
        y0 = (y * s.volts_per_metre + s.zero_volts - zero) / gain
        dy0, ddy0 = dy * s.volts_per_metre / gain, ddy * s.volts_per_metre / gain
        return y0, y0 + self.lag * dy0, dy0 + self.lag * ddy0

    def predicted(self, params: Any, state: np.ndarray, seg: int) -> np.ndarray:
        """What the gauge (through the host's calibration) and encoders would read."""
        s = self.cal.strain
        gain, zero = self._gauge(params)
        k0, pick, _ = self.segments[seg]
        # The gauge reads x_b at the start of each tick (row i is the state after i + 1
        # steps) through its amplifier's first-order filter, which read y0 at the start.
        y0, x0, _ = self._base0(params, seg)
        x = np.concatenate([[x0], state[:, 1]])
        a = self.alpha
        y, _ = lfilter([a], [1.0, a - 1.0], x, zi=[y0 - a * x0])
        rows = state[pick - k0 - 1]
        defl = (zero + gain * y[pick - k0] - s.zero_volts) / s.volts_per_metre
        return np.column_stack([defl, rows[:, 2 : 2 + len(self.joints)]])

    def modify_residual(
        self, params, pred_ts, meas_ts, model, return_pred_all, state=None, **_: Any
    ):
        pred = self.predicted(params, state, self.by_sensors[id(meas_ts)])
        res = (meas_ts.data - pred) / self.sigma
        pred_out = self.sysid.TimeSeries(meas_ts.times, pred, meas_ts.signal_mapping)
        return res, pred_out, meas_ts

    def rollout(self, *, initial_states, param_dicts, **kw: Any):
        """The toolbox's rollout, each segment's base started where the gauge put it as
        these parameters read the gauge (x = (V - zero) / gain)."""
        states = []
        for i, st in enumerate(initial_states):  # one segment, a column per parameter set
            _, x0, dx0 = self._base0(param_dicts[i], self.by_init[id(st)])
            st = np.array(st, copy=True)
            st[1], st[1 + self.nq] = x0, dx0
            states.append(st)
        return self.sysid.sysid_rollout(initial_states=states, **kw)

    def residual_fn(self) -> Callable[..., Any]:
        return self.sysid.build_residual_fn(
            models_sequences=self.seqs,
            build_model=self.build,
            custom_rollout=self.rollout,
            modify_residual=self.modify_residual,
            resample_true=False,
            n_threads=2,
        )

    def rms(self, params: Any) -> dict[str, float]:
        """RMS per signal, SI units, over every recording."""
        res, _, _ = self.residual_fn()(params.as_vector(), params)
        r = np.concatenate([np.asarray(x).reshape(-1, len(self.signals)) for x in res])
        r = r * self.sigma
        return {s: float(np.sqrt(np.mean(r[:, i] ** 2))) for i, s in enumerate(self.signals)}


def _param_dict(sysid: Any, problem: Problem, names: tuple[str, ...]) -> Any:
    pd = sysid.ParameterDict()
    for n in names:
        d = PARAMS[n]
        nominal = d.nominal(problem.spec, problem.cal)
        lo, hi = d.bounds(nominal)
        pd.add(sysid.Parameter(n, nominal=nominal, min_value=lo, max_value=hi))
        if nominal <= lo:  # (friction believed 0): LM stalls in a box's corner
            pd[n].value[:] = lo + 0.02 * (hi - lo)
    return pd


def _scale(names: tuple[str, ...], ident: dict[str, bool]) -> str:
    if "base.mass" not in names:
        return "the weighed base mass (base.mass, an input): it fixes K_b and the gauge gain"
    if ident.get("base.mass"):
        return (
            "the encoders' view of the base through the servos' finite bandwidth fixed "
            "base.mass (weak on a real testbed: weigh the base)"
        )
    return (
        "nothing: K_b, H_b and the gauge gain share one scale; only K_b/H_b and the gain "
        "against H_bm/H_b are determined. Weigh the base and fit without base.mass"
    )


def identify(
    records: list[Measured],
    model_path: Path,
    cal: Calibration,
    names: tuple[str, ...],
    progress: Callable[[str], None] | None = None,
) -> Fitted:
    """Fit `names` to the recordings; the unidentifiable ones are kept nominal and the
    rest fitted again without them."""
    t0 = time.perf_counter()
    problem = Problem(model_path, cal, records)
    foreign = [n for n in names if joint_of(n) not in (None, *problem.joints)]
    if foreign:
        raise IdentifyError(
            f"--fit {', '.join(foreign)}: the arm recorded has joints {' '.join(problem.joints)}"
        )
    sysid = problem.sysid
    initial = _param_dict(sysid, problem, names)
    before = problem.rms(initial)
    say = progress or (lambda _m: None)
    iters = 0

    def run(start: Any, max_iter: int = MAX_ITER) -> tuple[Any, Any]:
        """LM until the cost stops falling (relative change under STALL): past that
        point mujoco.minimize only raises its regulariser, each try a full set of
        rollouts, waiting for a step tolerance that mixed units make hard to state."""
        nonlocal iters
        held: list[Any] = []
        residual = problem.residual_fn()
        best: list[Any] = [math.inf, None]  # the lowest cost evaluated, and where
        trials = [0]

        def counted(x: Any, params: Any, **kw: Any) -> Any:
            out = residual(x, params, **kw)
            if np.ndim(x) == 2 and np.shape(x)[1] > 1:  # a Jacobian's columns: a new step
                trials[0] = 0
                return out
            cost = float(np.sum(np.concatenate([np.ravel(r) for r in out[0]]) ** 2))
            if cost < best[0]:
                best[:] = [cost, np.array(x, dtype=float).ravel()]
            trials[0] += 1
            if trials[0] > MAX_TRIALS and held:
                raise _StalledError
            return out

        def tick(trace: list[Any]) -> None:
            held[:] = trace
            y = float(trace[-1].objective)
            say(f"identify: iteration {len(trace)}, cost {y:.4g}")
            if len(trace) >= 3 and trace[-2].objective - y < STALL * y:
                raise _StalledError

        try:
            opt, result = sysid.optimize(
                initial_params=start,
                residual_fn=counted,
                optimizer="mujoco",
                verbose=False,
                max_iters=max_iter,
                eps=1e-6,
                iter_callback=tick,
                output=io.StringIO(),  # its table: not on stdout
            )
            iters += len(result.extras.get("objective", [])) or max_iter
            return opt, result
        except _StalledError:
            last = held[-1]
            opt = start.copy()  # (where the optimiser stands: its last accepted step)
            opt.update_from_vector(best[1])
            iters += len(held)
            extras = {
                "objective": [e.objective for e in held],
                "candidate": [np.asarray(e.candidate).ravel() for e in held],
            }
            return opt, OptimizeResult(x=last.candidate, jac=last.jacobian, extras=extras)

    opt, result = run(initial)
    if not np.all(np.isfinite(opt.as_vector())):
        raise IdentifyError("the fit did not converge (a parameter went non-finite)")
    half = half_widths(problem, opt, result)
    values = opt.as_vector()
    ident = {
        n: bool(np.isfinite(h) and h <= UNIDENTIFIABLE * abs(v))
        for n, v, h in zip(names, values, half, strict=True)
    }
    # The unidentifiable go back to nominal; the rest are fitted again without them,
    # unless nominal already lies within their interval (the fit would not move).
    moved = [n for n in names if not ident[n] and not holds(opt[n], half[names.index(n)])]
    if moved and any(ident.values()):
        keep = tuple(n for n in names if ident[n])
        again = _param_dict(sysid, problem, keep)
        for n in keep:
            again[n].value[:] = opt[n].value
        opt2, result2 = run(again, max_iter=MAX_ITER // 3)
        half2 = dict(zip(keep, half_widths(problem, opt2, result2), strict=True))
        fitted = {n: float(opt2[n].value[0]) for n in keep}
        final, start, result = opt2, again, result2
    else:
        half2 = dict(zip(names, half, strict=True))
        fitted = {n: float(opt[n].value[0]) for n in names if ident[n]}
        final = opt if any(ident.values()) else initial
        for n in names:
            if not ident[n]:
                final[n].value[:] = final[n].nominal
        start = initial
    after = problem.rms(final)
    if not all(math.isfinite(v) for v in after.values()):
        raise IdentifyError("the fit did not converge (the fitted model's rollout diverged)")
    out: dict[str, dict[str, Any]] = {}
    for n in names:
        nominal = float(initial[n].nominal[0])
        d = PARAMS[n]
        if ident[n]:
            v, h = fitted[n], float(half2[n])
            out[n] = {
                "value": v,
                "lo": v - h,
                "hi": v + h,
                "nominal": nominal,
                "identifiable": True,
                "unit": d.unit,
            }
        else:
            h = float(half[names.index(n)])
            v0 = float(values[names.index(n)])
            out[n] = {
                "value": nominal,
                "lo": v0 - h if math.isfinite(h) else None,
                "hi": v0 + h if math.isfinite(h) else None,
                "nominal": nominal,
                "identifiable": False,
                "unit": d.unit,
                "needs": d.excitation,
            }
    parts = {"problem": problem, "initial": start, "opt": final, "result": result}
    return Fitted(
        out,
        before,
        after,
        _scale(names, ident),
        iters,
        time.perf_counter() - t0,
        {n: out[n]["value"] for n in names},
        parts,
    )
