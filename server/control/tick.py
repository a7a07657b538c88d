"""The one control tick (SPEC §11): read → controllers → limits → write → row.

The live loop and every replay (headless, `trep compare`, in the console through
the live loop) call `tick` and nothing else per period, so a recording replayed
through the same preset reproduces every column bit for bit by construction.
"""

from __future__ import annotations

import logging

from server.control.controller import Controller, TickOutput
from server.control.gamepad import OperatorCommand
from server.plant.base import Plant, Reading
from server.signals import LOG_COLUMNS

log = logging.getLogger(__name__)

N_COLUMNS = len(LOG_COLUMNS)
Row = tuple[float, ...]


def tick(plant: Plant, ctrl: Controller, cmd: OperatorCommand, t: float, halt: bool) -> Row:
    """One period: `cmd` is the operator command the controllers act on; `halt` says
    the operator is gone (stale input, page closed, pad lost), which zeroes the
    command at once (SPEC §5), unlike a deadman release, which ramps at the
    acceleration limit.  `t` is the session time of the row.  Returns the log row."""
    if halt:
        ctrl.shaper.stop()
    r = plant.read()
    if plant.diagnostics()[0] and not ctrl.estop:
        # A plant fault (I/O box silent, its watchdog, a driver fault) stops the arms
        # within this tick, and like an e-stop holds until an operator reset.
        ctrl.estop = True
        log.error("plant fault %d: arms stopped; reset once the plant answers",
                  plant.diagnostics()[0])  # fmt: skip
    out = ctrl.step(r.q, r.dq, r.defl, cmd)
    plant.write(out.dq)
    return state_row(t, r, out, cmd)


def state_row(t: float, r: Reading, out: TickOutput, cmd: OperatorCommand) -> Row:
    """Values in LOG_COLUMNS order.  True state where the plant has it, else measured."""
    tr = r.truth
    if tr is not None:
        x_b, dx_b, q, dq = tr.x_b, tr.dx_b, tr.q, tr.dq
    else:
        x_b, dx_b, q, dq = r.defl, float("nan"), r.q, r.dq
    u, lo, ku, kl = out.u, out.l, out.kin_u, out.kin_l
    return (
        t, x_b, dx_b, r.defl,
        q[0], q[1], q[2], q[3],
        dq[0], dq[1], dq[2], dq[3],
        *out.dq,
        ku.x, ku.y, kl.x, kl.y,
        *out.v_u, *out.v_l,
        u.det, lo.det,
        u.sigma, lo.sigma,
        u.latched, lo.latched,
        u.mismatch, lo.mismatch,
        cmd.deadman, out.estop,
        u.stalled, lo.stalled,
        out.scale, out.flags,
        out.vs_u, out.vs_l, out.rns_singular, out.xb_est, out.dxb_est,
    )  # fmt: skip
