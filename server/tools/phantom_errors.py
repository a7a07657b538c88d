"""The predictive display's error, headless (SPEC §9 `predict_tip_err_p95_mm`, §12).

The onboard robot is the sim plant with its SPEC defaults (sensor noise, servo
bandwidth, limits), driven by a seeded operator who moves both sticks at a human
rate and lets go now and then.  Every RESYNC of onboard time the ground's twin
(ground/twin.py, noiseless) is set to the state that came down and run ahead
with the same inputs; what it showed as the phantom — the prediction one round
trip ahead, up to the next re-sync — is held against what the robot then did."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from server.control.config import N_STATE, ControlConfig
from server.control.controller import Controller
from server.control.gamepad import map_input
from server.control.modelcheck import analytic_model
from server.control.modes import preset, presets_for
from server.control.tick import N_COLUMNS, command_numbers, run_ticks
from server.ground.ensemble import FLOOR_MM, MEMBERS, Ensemble, band
from server.ground.twin import SHOWN, Twin, feeds_back
from server.plant.base import SENSOR_STATE
from server.plant.sim import SHIPPED_MODELS, SimConfig, SimPlant, links_of, load_model
from server.signals import N_AXES, N_BUTTONS, ROW_COLUMNS

PAD_S = 0.02
RESYNC_S = 0.1  # the SPEC's least re-sync rate (10 Hz): the worst the live phantom does
SLEW = 0.06  # per pad frame: full deflection in a third of a second
DEADMAN = 4
_C = {name: i for i, name in enumerate(ROW_COLUMNS)}
_SHOWN_IDX = [_C["t"]] + [_C[n] for n in SHOWN]


def before_tick(ctrl: Controller, plant: SimPlant) -> np.ndarray:
    """What the loop publishes beside a row (control/loop.py `before_tick`)."""
    pre = np.zeros(N_STATE + SENSOR_STATE)
    pre[:N_STATE] = ctrl.s
    plant.sensor_state_into(pre[N_STATE:])
    return pre


def operator_track(cfg: ControlConfig, seconds: float, seed: int) -> tuple[np.ndarray, ...]:
    """A seeded operator's pad, as the loop maps it: both sticks to new places every
    0.4-1.2 s at a human rate, the deadman let go one segment in six."""
    rng = np.random.default_rng(seed)
    n = round(seconds / PAD_S)
    held = np.zeros(N_AXES)
    want, deadman, until = np.zeros(N_AXES), False, 0.0
    times, cmds = np.arange(n) * PAD_S, np.zeros((n, 6))
    for i, t in enumerate(times):
        if t >= until:
            until = t + rng.uniform(0.4, 1.2)
            deadman = t > 0.1 and rng.random() > 1 / 6
            want = rng.uniform(-1.0, 1.0, N_AXES)
        held += np.clip(want - held, -SLEW, SLEW)
        buttons = [0.0] * N_BUTTONS
        buttons[DEADMAN] = 1.0 if deadman else 0.0
        cmds[i] = command_numbers(map_input(cfg.input, held.tolist(), buttons))
    return times, cmds, np.zeros(n, dtype=np.bool_)


# Where the drive starts: elbows bent, away from the stretched home (a singularity,
# where J⁻¹ never starts)
START = {2: (1.2, 0.9, 1.9, -0.9), 3: (1.2, 0.6, 0.5, 1.9, -0.9)}


def phantom_errors(
    model: str,
    preset_name: str,
    round_trip_s: float = 6.0,
    seconds: float = 20.0,
    resync_s: float = RESYNC_S,
    seed: int = 1,
    onboard: Any = None,
    belief: Path | None = None,
    members: int = MEMBERS,
    band_every: int = 5,
    sensing: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The phantom's tip and x_b errors (mm) on `model` under `preset_name`, and its
    band's: at every `band_every`-th re-sync the ensemble (`members` twins drawing the
    noise, and a fit's intervals: ground/ensemble.py) is run from the same state, and
    each tick of the window checked against the band.
    `onboard`: the robot's own MjModel where it is not the file's (a payload the file
    does not know, as on hardware); the controllers and the twin always run the file
    (`belief`: another file of that robot, e.g. a fitted one).  `sensing`: the onboard
    sim's `truth_calibration` and the `calibration` believed (SimConfig's fields)."""
    path = belief or SHIPPED_MODELS[model]
    links = links_of(load_model(path))
    cfg = ControlConfig(links_u=links, **preset(preset_name, links))
    sim = SimConfig(model_path=path, seed=seed, q0=START[links], **(sensing or {}))  # noise on
    plant = SimPlant(sim, onboard)
    plant.activate()
    dt = plant.control_dt
    ctrl = Controller(cfg, dt, analytic_model(load_model(path)))  # what we believe
    times, cmds, halts = operator_track(cfg, seconds, seed)
    n = round(seconds / dt)
    every = round(resync_s / dt)
    rows = np.zeros((n, N_COLUMNS))
    pres: dict[int, np.ndarray] = {}
    for k in range(0, n, every):  # onboard, in pieces: what the loop publishes before each
        pres[k] = before_tick(ctrl, plant)
        run_ticks(plant, ctrl, times, cmds, halts, rows[k : k + every], k)
    doc = cfg.model_dump(mode="json")
    twin = Twin(path, dt, doc)
    ens = Ensemble(path, dt, doc, members)
    horizon = round(round_trip_s / dt)
    tip, xb, first = [], [], []
    inside, widths, x_inside = [], [], []
    for r, (k, pre) in enumerate(
        (k, p) for k, p in pres.items() if k >= round(1.0 / dt) and k + horizon + every <= n
    ):
        twin.sync(rows[k], pre)
        full = twin.run(times, cmds, halts, horizon + every)
        got = full[horizon:]
        real = rows[k + horizon : k + horizon + every]
        e = np.maximum(
            np.hypot(*(got[:, _C[f"ee_u_{a}"]] - real[:, _C[f"ee_u_{a}"]] for a in "xy")),
            np.hypot(*(got[:, _C[f"ee_l_{a}"]] - real[:, _C[f"ee_l_{a}"]] for a in "xy")),
        )
        tip.append(e * 1e3)
        if members and r % band_every == 0:
            track, to_k = (times, cmds, halts), k + horizon + every
            ran = [ens.resync(rows[k], pre, 0, None, track, to_k) for _ in ens.members]
            b = band(got[:, _SHOWN_IDX], [m[horizon:][:, _SHOWN_IDX] for m in ran]) * 1e3
            inside.append(e * 1e3 <= b[:, 0] + FLOOR_MM)
            x_err = np.abs(got[:, _C["x_b"]] - real[:, _C["x_b"]]) * 1e3
            x_inside.append(x_err <= b[:, 1] + FLOOR_MM / 10)
            widths.append(b[:, 0])
        first.append(float(np.max(np.abs(full[0] - rows[k])[[_C["ee_u_x"], _C["ee_u_y"]]])))
        xb.append(np.abs(got[:, _C["x_b"]] - real[:, _C["x_b"]]) * 1e3)
    t, x = np.concatenate(tip), np.concatenate(xb)
    travel = float(np.sum(np.hypot(np.diff(rows[:, _C["ee_u_x"]]), np.diff(rows[:, _C["ee_u_y"]]))))
    return {
        "model": model,
        "preset": preset_name,
        "round_trip_s": round_trip_s,
        # whether its onboard law feeds the gauge's noise into motion (SPEC §12: the
        # 0.5 mm target is for those that do not; 1.0 mm, the band covering, for these)
        "feeds_noise": feeds_back(cfg),
        "resyncs": len(tip),
        "tip_err_p95_mm": float(np.percentile(t, 95)),
        "tip_err_max_mm": float(t.max()),
        # the same figure over the first and the second half of the re-syncs: a
        # phantom that drifted away would grow
        "tip_err_p95_halves_mm": [
            float(np.percentile(np.concatenate(h), 95))
            for h in (tip[: len(tip) // 2], tip[len(tip) // 2 :])
        ],
        # each re-sync starts where the robot was measured: the first tick's tip error
        "resync_tip_err_max_mm": max(first) * 1e3,
        "x_b_err_p95_mm": float(np.percentile(x, 95)),
        "x_b_rms_mm": float(math.sqrt(np.mean(rows[:, _C["x_b"]] ** 2)) * 1e3),
        "tip_travel_m": travel,
        # the band (SPEC §12): the share of checked ticks whose tip (x_b) lay inside it,
        # and its width
        "band_members": members,
        "band_coverage": float(np.mean(np.concatenate(inside))) if inside else None,
        "band_x_b_coverage": float(np.mean(np.concatenate(x_inside))) if inside else None,
        "band_tip_p50_mm": float(np.median(np.concatenate(widths))) if inside else None,
        "band_tip_p95_mm": float(np.percentile(np.concatenate(widths), 95)) if inside else None,
    }


def phantom_table(
    round_trip_s: float = 6.0, seconds: float = 20.0, progress: Any = None
) -> list[dict[str, Any]]:
    """Every preset of both shipped models."""
    out = []
    for model in SHIPPED_MODELS:
        for name in presets_for(links_of(load_model(SHIPPED_MODELS[model]))):
            out.append(phantom_errors(model, name, round_trip_s, seconds))
            if progress is not None:
                r = out[-1]
                progress(f"phantom: {model} {name}: tip p95 {r['tip_err_p95_mm']:.3f} mm")
    return out
