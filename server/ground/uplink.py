"""What the ground sends up the link, as the loop will take it (SPEC §12): each input
when it lands and the command it makes there, the mode sets on their way, and the
command track a run of the twin is given from them."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from server.control.config import InputConfig
from server.control.gamepad import NEUTRAL, Arbiter, map_input


@dataclass(frozen=True)
class Sent:
    """One operator input sent up: when it lands onboard (monotonic s), and the
    command it makes there (the six numbers of the compiled tick, and its halt)."""

    lands: float
    cmd: tuple[float, ...]
    halt: bool
    deadman: bool
    planned: bool = False  # a committed plan's frame (the loop's own: never stale)


@dataclass(frozen=True)
class ModesSent:
    """A mode set sent up: when it lands onboard (monotonic s), the version the loop
    will have with it, and its document (the loop applies it at the tick it lands)."""

    lands: float
    version: int
    doc: dict[str, Any]


def command_of(
    icfg: InputConfig, axes: Sequence[float], buttons: Sequence[float], connected: bool
) -> tuple[tuple[float, ...], bool, bool]:
    """An input as the loop maps it (control/loop.py `operator`): its six numbers, its
    halt, and whether the pad's deadman is held (a page gone is neutral and halted)."""
    from server.control.tick import command_numbers

    pad = map_input(icfg, list(axes), list(buttons))
    return command_numbers(pad if connected else NEUTRAL), not connected, bool(pad.deadman)


def track(
    sent: Sequence[Sent],
    t_of: Callable[[float], float],
    t0: float,
    armed: bool,
    stale_s: float | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The command track of a run starting at session time t0: the input in force at
    t0, then each one from the tick it lands on (`t_of`: monotonic → session time).
    Unarmed (after a start or a reset) a held deadman is neutral until it is let go
    once, as the loop has it.  `stale_s`: the loop's staleness limit; where no input
    lands for longer, the command is neutral and halted until the next one lands
    (a committed plan's frames are the loop's own: they never go stale).

    A committed plan drives from its first frame to its last (its end, or where a
    cancel lands): the page's inputs sent after it, which land meanwhile, are ignored
    onboard, and once it ends the deadman must be let go again (control/loop.py)."""
    sent = as_the_loop_takes(sent)
    arb = Arbiter(armed)  # (the loop's own rule)
    landed: list[tuple[float, tuple[float, ...], bool]] = []
    for i, s in enumerate(sent):
        t = t_of(s.lands)
        if s.planned:
            arb.plan_frame()
        else:
            arb.operator_frame()
            arb.landed(s.deadman)
        cmd = s.cmd if arb.acts(False) else (0.0, 0.0, 0.0, 0.0, 0.0, s.cmd[5])
        landed.append((t, cmd, s.halt))
        nxt = t_of(sent[i + 1].lands) if i + 1 < len(sent) else math.inf
        if stale_s is not None and not s.planned and nxt - t > stale_s:
            # (control/loop.py `operator`: stale once older than the limit, strictly)
            landed.append((t + stale_s + 1e-9, (0.0, 0.0, 0.0, 0.0, 0.0, cmd[5]), True))
    rows: list[tuple[float, tuple[float, ...], bool]] = []
    for t, cmd, halt in landed:
        if t <= t0:
            rows = [(t0, cmd, halt)]  # (the newest before t0 is the one in force)
        else:
            rows.append((t, cmd, halt))
    if not rows or rows[0][0] > t0:  # nothing in force yet: neutral
        rows.insert(0, (t0, (0.0,) * 6, False))
    times = np.array([r[0] for r in rows], dtype=np.float64)
    cmds = np.array([r[1] for r in rows], dtype=np.float64).reshape(len(rows), 6)
    halts = np.array([r[2] for r in rows], dtype=np.bool_)
    return times, cmds, halts


def as_the_loop_takes(sent: Sequence[Sent]) -> list[Sent]:
    """The inputs the loop acts on, in landing order: of those noted after a plan's
    first frame (sent after its commit: the link keeps the order), the page's that
    land before its last are dropped (the plan drives then)."""
    ends = [s.lands for s in sent if s.planned]
    if not ends:
        return list(sent)
    end, out, after_plan = max(ends), [], False
    for s in sent:
        after_plan = after_plan or s.planned
        if after_plan and not s.planned and s.lands <= end:
            continue
        out.append(s)
    out.sort(key=lambda s: s.lands)  # (stable: as noted where two land together)
    return out
