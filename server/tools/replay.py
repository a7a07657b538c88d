"""Headless replay (SPEC §8.1): operator input through a preset on the sim plant.

Runs as fast as the machine allows (no sleeping) and writes one row per control
tick with the §8.2 columns.  Output is written to a temporary file beside the
target and renamed at the end, so a failed run leaves no partial file.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Iterable
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray
from pydantic import ConfigDict, Field

from server.control.controller import ControlConfig, Controller
from server.control.gamepad import map_input
from server.control.modelcheck import analytic_model
from server.control.modes import DEFAULT_PRESET, preset
from server.control.tick import N_COLUMNS, command_numbers, run_ticks
from server.errors import ConfigError
from server.inputfile import InputTrack
from server.overrides import apply_overrides
from server.plant.sim import SimConfig, SimPlant, load_model, model_links

if TYPE_CHECKING:
    from server.recording.as_csv import StateCsvWriter

log = logging.getLogger(__name__)


class ReplayConfig(ControlConfig):
    """The controllers' settings plus the sim plant's: what `--set` can change."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    sim: SimConfig = Field(default_factory=SimConfig)


def make_config(
    preset_name: str | None, overrides: Iterable[str] = (), start: dict[str, Any] | None = None
) -> ReplayConfig:
    """The preset's arm modes on defaults (or on a recording's modes at its start, `start`),
    then the `--set` overrides on top.  The model (`sim.model_path`) says which presets
    apply; with none named, a model whose arms differ from `start`'s takes its default."""
    overrides = list(overrides)
    base = ReplayConfig(**start) if start is not None else ReplayConfig()
    sim_only = [o for o in overrides if o.startswith("sim.")]
    links = model_links(apply_overrides(base, sim_only).sim.model_path)
    if start is not None and links != base.links_u:
        raise ConfigError(
            f"the recording was made with a {base.links_u}-link upper arm and the model has "
            f"{links} links: replay it with --model {'redundant' if base.links_u == 3 else 'trep'}"
        )
    if preset_name is None and links != base.links_u:
        preset_name = DEFAULT_PRESET[links]
    if preset_name is not None:
        arms = {k: v.model_dump() for k, v in preset(preset_name, links).items()}
        base = ReplayConfig.model_validate({**base.model_dump(), **arms, "links_u": links})
    return apply_overrides(base, overrides)


Progress = Callable[[int, int], None]
SC_METHODS = ("sc", "sc-e")  # whose direction is judged against SC's promise σ·sgn(det J)·u
PIECE_S = 20.0  # a long replay runs in pieces of this much sim time, for its progress


def commands(track: InputTrack, cfg: ReplayConfig) -> tuple[np.ndarray, np.ndarray]:
    """The track's rows as the controllers' commands (u_x, u_y, l_x, l_y, deadman,
    estop) and halts: the pad mapping is applied once per distinct row, a row equal to
    the one before (a stick held, the pad at rest) taking its command."""
    pad = np.hstack([track.axes, track.buttons])
    new = np.ones(len(pad), dtype=bool)
    new[1:] = (pad[1:] != pad[:-1]).any(axis=1)
    first = np.flatnonzero(new)
    rows = zip(track.axes[first].tolist(), track.buttons[first].tolist(), strict=True)
    mapped = [command_numbers(map_input(cfg.input, axes, buttons)) for axes, buttons in rows]
    cmds = np.array(mapped, dtype=np.float64).reshape(len(first), 6)[np.cumsum(new) - 1]
    halts = track.halt if track.halt is not None else np.zeros(len(track.t), dtype=bool)
    return cmds, halts.astype(bool)


Rows = Callable[[int, int], NDArray[np.float64]]  # (k0, k1): where ticks k0..k1-1 go


def ticks(track: InputTrack, dt: float) -> int:
    """How many control ticks a replay of the track runs (its last input row included)."""
    return math.floor(track.duration / dt + 1e-9) + 1


def run_replay(
    track: InputTrack,
    cfg: ReplayConfig,
    progress: Progress | None = None,
    sink: Callable[[NDArray[np.float64]], None] | None = None,
    events: bool = True,
    overrides: Iterable[str] = (),
) -> NDArray[np.float64]:
    """Simulate; returns the log, shape (ticks, len(ROW_COLUMNS)).  Each finished
    piece also goes to `sink` (a CSV writer) while the next one is simulated.

    A recording's own session events (`track.events`: e-stops, resets, mode sets) are
    applied at their ticks, as the live loop applied them, unless `events` is False; a
    recorded mode set gets the `overrides` (`--set`) on top, like the start modes."""
    out_log = np.empty((ticks(track, cfg.sim.control_dt), N_COLUMNS))
    _simulate(track, cfg, lambda k0, k1: out_log[k0:k1], sink, progress, events, overrides)
    return out_log


def stream_replay(
    track: InputTrack,
    cfg: ReplayConfig,
    writer: StateCsvWriter,
    progress: Progress | None = None,
    events: bool = True,
    overrides: Iterable[str] = (),
    tap: Callable[[NDArray[np.float64]], None] | None = None,
) -> int:
    """run_replay straight into a CSV writer, each piece in rows the writer lends and
    takes back once written: a few pieces in memory, not the whole log (170 MB for five
    minutes, whose first touch alone costs 0.15 s here).  `tap` sees each piece first
    (the figures).  Returns the rows written."""

    def sink(rows: NDArray[np.float64]) -> None:
        if tap is not None:
            tap(rows)
        writer.add(rows)

    return _simulate(
        track, cfg, lambda k0, k1: writer.buffer(k1 - k0), sink, progress, events, overrides
    )


def figures_replay(
    track: InputTrack, cfg: ReplayConfig, events: bool = False
) -> dict[str, float | int | bool | None]:
    """A replay's §8.1 figures alone (`trep sweep`), accumulated piece by piece through
    one reused piece of rows: memory stays flat however long the input."""
    from server.tools.figures import Figures

    figs = Figures(cfg.links_u, sc_sign=cfg.upper.ik in SC_METHODS)
    piece = np.empty((max(round(PIECE_S / cfg.sim.control_dt), 1), N_COLUMNS))
    _simulate(track, cfg, lambda k0, k1: piece[: k1 - k0], figs.add, None, events, ())
    return figs.finish()


def _simulate(
    track: InputTrack,
    cfg: ReplayConfig,
    rows_for: Rows,
    sink: Callable[[NDArray[np.float64]], None] | None,
    progress: Progress | None,
    events: bool,
    overrides: Iterable[str],
) -> int:
    plant = SimPlant(cfg.sim)
    plant.configure()
    plant.activate()
    dt = plant.control_dt
    # The controllers believe model_path, whatever the plant runs (SPEC §14).
    belief = plant.model if cfg.sim.plant_model is None else load_model(cfg.sim.model_path)
    ctrl = Controller(cfg, dt, analytic_model(belief))
    n = ticks(track, dt)
    cmds, halts = commands(track, cfg)
    times = np.ascontiguousarray(track.t, dtype=np.float64)
    piece = max(round(PIECE_S / dt), 1)
    pending = [e for e in track.events if e.tick < n] if events else []
    overrides = list(overrides)
    k0 = 0
    while k0 < n:
        while pending and pending[0].tick == k0:  # what the loop applied before tick k0
            ev = pending.pop(0)
            if ev.estop:
                ctrl.request_estop()
            if ev.reset:
                ctrl.request_home(ev.ready)
            if ev.disturb:
                plant.disturb(ev.disturb)
            if ev.config is not None:
                new = apply_overrides(ReplayConfig(**ev.config, sim=cfg.sim), overrides)
                ctrl.reconfigure(new)
                cmds, halts = commands(track, new)  # the pad mapping may have changed
        k1 = min(k0 + piece - k0 % piece, n, pending[0].tick if pending else n)
        rows = rows_for(k0, k1)
        run_ticks(plant, ctrl, times, cmds, halts, rows, k0)
        if sink is not None:
            sink(rows)
        if progress is not None:
            progress(k1, n)
        k0 = k1
    plant.deactivate()
    return n
