"""One tick of the plant and controller as one row of the §8.2 vocabulary.

Used by headless replay now and by the live loop and the recorder later, so a
column means the same everywhere.
"""

from __future__ import annotations

from server.control.controller import TickOutput
from server.control.gamepad import OperatorCommand
from server.plant.base import Reading
from server.signals import LOG_COLUMNS

N_COLUMNS = len(LOG_COLUMNS)


def state_row(t: float, r: Reading, out: TickOutput, cmd: OperatorCommand) -> tuple[float, ...]:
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
