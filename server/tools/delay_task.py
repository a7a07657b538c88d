"""The reach task through a space link, headless (SPEC §9 `delay_task_ratio`, §12).

A scripted operator takes the upper tip through a sequence of targets with a
proportional law on what the page would show him:

- `direct`: no link, the robot as it is (the baseline);
- `phantom`: through the link, the phantom (ground/predict.py, the same Phantom
  and twin the console runs), driven as if there were no delay;
- `wait`: through the link, the confirmed robot only, by move-and-wait: an
  open-loop move sized on the last confirmed error, then a wait until that move
  is confirmed, again and again.

The onboard robot is the sim plant with its SPEC defaults.  The task time is
onboard: from when the first input lands to when the tip is inside the last target
(the uplink's own delay is the link's, whatever the display).  The task begins once
the link has run a round trip (the ground has seen the robot, as in a session under
way).  Ground and onboard share one clock here: an input sent at t lands at t + up,
the state of t is seen at t + down."""

from __future__ import annotations

import math
from typing import Any, Literal

import numpy as np

from server.control.config import ControlConfig
from server.control.controller import Controller
from server.control.gamepad import map_input
from server.control.modelcheck import analytic_model
from server.control.modes import preset
from server.control.tick import N_COLUMNS, command_numbers, run_ticks
from server.ground.predict import in_process
from server.ground.uplink import Sent
from server.plant.sim import SHIPPED_MODELS, SimConfig, SimPlant
from server.signals import N_AXES, N_BUTTONS, ROW_COLUMNS
from server.tools.phantom_errors import START, before_tick

Mode = Literal["direct", "phantom", "wait"]
PAD_S = 0.02
DEADMAN = 4
SLEW = 0.06  # the hand's rate: a full stick in a third of a second
TARGETS = ((0.12, 0.12), (-0.10, 0.15), (0.05, 0.09), (-0.06, 0.17))  # the upper tip, m
RADIUS = 0.01  # inside it the target is reached
GAIN = 25.0  # stick per metre of error (the scripted reacher's)
MOVE_STICK = 0.5  # move-and-wait: the stick of an open-loop move
_C = {name: i for i, name in enumerate(ROW_COLUMNS)}
EX, EY = _C["ee_u_x"], _C["ee_u_y"]


def _stick(err: float) -> float:
    v = max(-1.0, min(1.0, GAIN * err))
    return 0.0 if abs(err) < 1e-4 else math.copysign(max(abs(v), 0.12), v)


def reach_task(
    mode: Mode,
    round_trip_s: float = 6.0,
    time_limit_s: float = 120.0,
    preset_name: str = "sc",
    seed: int = 1,
) -> dict[str, Any]:
    up = down = 0.0 if mode == "direct" else round_trip_s / 2
    path = SHIPPED_MODELS["trep"]
    cfg = ControlConfig(**preset(preset_name))
    plant = SimPlant(SimConfig(model_path=path, seed=seed, q0=START[2]))
    plant.activate()
    dt = plant.control_dt
    ctrl = Controller(cfg, dt, analytic_model(plant.model))
    per = round(PAD_S / dt)
    start = up + down + 0.5  # the task begins with the ground in step with the robot
    frames = round((start + time_limit_s) / PAD_S)
    rows = np.zeros((frames * per, N_COLUMNS))
    pres = np.zeros((frames, len(before_tick(ctrl, plant))))
    times, cmds = np.zeros(frames), np.zeros((frames, 6))
    halts = np.zeros(frames, dtype=np.bool_)
    phantom, clock = in_process(path, dt, cfg)  # (its twin made only if it is asked)
    held = np.zeros(N_AXES)
    aim = 0  # the target the operator goes for
    reached = 0  # the targets the robot has reached, onboard
    done_t: float | None = None
    move_until = -1.0  # move-and-wait: the end of the move under way
    held_move = np.zeros(2)
    confirm_at = 0.0  # …and when the state at its end will have come down
    sent = 0
    for f in range(frames):
        t = f * PAD_S
        clock[0] = t
        k = f * per
        # onboard first: the ticks of this frame, with what has landed by then
        pres[f] = before_tick(ctrl, plant)
        run_ticks(plant, ctrl, times[:sent], cmds[:sent], halts[:sent], rows[k : k + per], k)
        while (
            reached < len(TARGETS)
            and math.dist(rows[k + per - 1, [EX, EY]], TARGETS[reached]) < RADIUS
        ):
            reached += 1
        if reached == len(TARGETS):
            done_t = (k + per - 1) * dt
            break
        # what the page shows now
        seen_f = round((t - down) / PAD_S)
        if seen_f < 0:
            tip = rows[0, [EX, EY]]
        elif mode == "phantom":
            status = {"heartbeat_ns": seen_f * PAD_S * 1e9, "armed": 1.0}
            phantom.step({"row": rows[seen_f * per], "pre": pres[seen_f], "status": status}, up, dt)
            p = phantom.latest
            tip = np.array([p["ee_u_x"], p["ee_u_y"]]) if p else rows[seen_f * per, [EX, EY]]
        else:
            tip = rows[seen_f * per, [EX, EY]]
        # the operator
        want = np.zeros(N_AXES)
        if t >= start and aim < len(TARGETS):
            ex, ey = np.subtract(TARGETS[aim], tip)
            close = math.hypot(ex, ey) < 0.5 * RADIUS
            if mode != "wait":
                if close:
                    aim += 1
                else:
                    want[0], want[1] = _stick(ex), -_stick(ey)  # (+y is down on the stick)
            elif t < move_until:
                want[0:2] = held_move
            elif t >= confirm_at:  # the last move confirmed: look, then move again
                if close:
                    aim += 1
                else:
                    d = math.hypot(ex, ey)
                    held_move = np.array([ex, -ey]) / d * MOVE_STICK
                    speed = MOVE_STICK * cfg.input.speed
                    move_until = t + d / speed
                    confirm_at = move_until + up + down + 0.3  # (and the arm settled)
                    want[0:2] = held_move
        held += np.clip(want - held, -SLEW, SLEW)
        buttons = [0.0] * N_BUTTONS
        buttons[DEADMAN] = 1.0
        c = command_numbers(map_input(cfg.input, held.tolist(), buttons))
        times[sent], cmds[sent] = t + up, c
        sent += 1
        phantom.note_sent(Sent(t + up, tuple(c), False, True))
    return {
        "mode": mode,
        "round_trip_s": 0.0 if mode == "direct" else round_trip_s,
        "reached": reached,
        "task_s": None if done_t is None else done_t - start - up,
        "phantom_resyncs": phantom.resyncs,
    }


def delay_task(round_trip_s: float = 6.0) -> dict[str, Any]:
    """`delay_task_ratio` (the phantom's) and move-and-wait's beside it."""
    runs = {m: reach_task(m, round_trip_s) for m in ("direct", "phantom", "wait")}
    base = runs["direct"]["task_s"]

    def ratio(m: str) -> float:
        t = runs[m]["task_s"]
        return float("nan") if t is None or not base else t / base

    return {
        "delay_task_ratio": ratio("phantom"),
        "delay_task_ratio_move_and_wait": ratio("wait"),
        "delay_task_runs": runs,
    }
