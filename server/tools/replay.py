"""Headless replay (SPEC §8.1): operator input through a preset on the sim plant.

Runs as fast as the machine allows (no sleeping) and writes one row per control
tick with the §8.2 columns.  Output is written to a temporary file beside the
target and renamed at the end, so a failed run leaves no partial file.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Iterable

import numpy as np
from numpy.typing import NDArray
from pydantic import ConfigDict, Field

from server.control.controller import ControlConfig, Controller
from server.control.gamepad import NEUTRAL, map_input
from server.control.modes import preset
from server.control.tick import N_COLUMNS, tick
from server.inputfile import InputTrack
from server.overrides import apply_overrides
from server.plant.sim import SimConfig, SimPlant

log = logging.getLogger(__name__)


class ReplayConfig(ControlConfig):
    """The controllers' settings plus the sim plant's: what `--set` can change."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    sim: SimConfig = Field(default_factory=SimConfig)


def make_config(preset_name: str, overrides: Iterable[str] = ()) -> ReplayConfig:
    """The preset's arm modes on defaults, then the `--set` overrides on top."""
    base = ReplayConfig(**preset(preset_name))
    return apply_overrides(base, overrides)


Progress = Callable[[int, int], None]


def run_replay(
    track: InputTrack, cfg: ReplayConfig, progress: Progress | None = None
) -> NDArray[np.float64]:
    """Simulate; returns the log, shape (ticks, len(LOG_COLUMNS))."""
    plant = SimPlant(cfg.sim)
    plant.configure()
    plant.activate()
    dt = plant.control_dt
    ctrl = Controller(cfg, dt)
    n = math.floor(track.duration / dt + 1e-9) + 1
    out_log = np.empty((n, N_COLUMNS))
    times = track.t.tolist()
    axes = track.axes.tolist()
    buttons = track.buttons.tolist()
    icfg = cfg.input
    halts = track.halt.tolist() if track.halt is not None else None
    nrows, row, cmd, halt = len(times), -1, NEUTRAL, False
    every = max(n // 100, 1)
    for k in range(n):
        t = k * dt
        moved = False
        while row + 1 < nrows and times[row + 1] <= t + 1e-9:
            row += 1
            moved = True
        if moved:
            cmd = map_input(icfg, axes[row], buttons[row])
            halt = halts is not None and halts[row]
        out_log[k] = tick(plant, ctrl, cmd, t, halt)
        if progress is not None and k % every == 0:
            progress(k, n)
    plant.deactivate()
    if progress is not None:
        progress(n, n)
    return out_log
