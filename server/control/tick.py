"""The control tick (SPEC §11): read → controllers → limits → write → row.

Compiled once per machine ahead of time (server/jit: numba's code generation,
loaded without numba) and run the same way on every plant.  Each backend brings
its compiled read and write (`Plant.kernel`, plant/base.py); for each one this
module compiles

- `tick_<name>`: one tick, the plant's read, `control_tick` (controllers, limits,
  the §8.2 row) and the plant's write, in one call: what the live loop runs
  (`tick`), around the backend's Python side (`prepare`, `finish`: the hardware's
  UDP packets);
- `run_<name>`, for a backend that needs no Python between ticks (the sim): many
  ticks in one call, what every replay runs (`run_ticks`: headless, `trep compare`,
  the experiments), so a recording replayed through its preset gives every column
  to the last bit.

Nothing here asks which plant it has.
"""

from __future__ import annotations

import functools
import math
import time
from types import ModuleType
from typing import Any

import numpy as np

from server.control.config import ControlConfig, Params, State, params_from, state_from, state_into
from server.control.controller import Controller, TickOutput, control_step
from server.control.gamepad import NEUTRAL, OperatorCommand
from server.control.limits import ZERO, Joints
from server.jit import Exports, build_library, jit, jit_inline
from server.plant.base import Plant, PlantKernel
from server.plant.factory import KERNELS, plant_libraries
from server.signals import ROW_COLUMNS

N_COLUMNS = len(ROW_COLUMNS)  # the row of every model (signals.ROW_COLUMNS)
_C = {name: i for i, name in enumerate(ROW_COLUMNS)}
DQ_CMD = _C["dq_cmd_u1"]  # dq_cmd_u1 … dq_cmd_l2 follow in order
# Where the row's groups start (each group's columns follow in order in signals.py).
C_T, C_X_B, C_DX_B, C_DEFL = _C["t"], _C["x_b"], _C["dx_b"], _C["defl_meas"]
C_Q, C_DQ, C_EE, C_CMD, C_DET = _C["q_u1"], _C["dq_u1"], _C["ee_u_x"], _C["cmd_u_x"], _C["det_j_u"]
C_SIGMA, C_LATCH, C_MISMATCH = _C["sigma_u"], _C["latch_u"], _C["mismatch_u"]
C_DEADMAN, C_ESTOP, C_STALL = _C["deadman"], _C["estop"], _C["stall_u"]
C_SCALE, C_FLAGS, C_VS = _C["limit_scale"], _C["limit_flags"], _C["vs_u"]
C_RNS, C_XB_EST, C_HOMING = _C["rns_singular"], _C["xb_est"], _C["homing"]
C_Q3, C_DQ3, C_CMD3, C_DET_JE, C_SING = (
    _C[c] for c in ("q_u3", "dq_u3", "dq_cmd_u3", "det_je_u", "sing_u")
)


@jit
def control_tick(
    p: Params,
    s: State,
    t: float,
    q: Joints,
    dq: Joints,
    defl: float,
    fault: bool,
    x_b: float,
    dx_b: float,
    q_log: Joints,
    dq_log: Joints,
    cmd: OperatorCommand,
    halt: bool,
    row: np.ndarray,
) -> State:
    """Measured signals (q, dq in joint slots, defl) and the operator command in; the
    row out (ROW_COLUMNS: its dq_cmd columns are what to write), and the controllers'
    new state.

    `halt` says the operator is gone (stale input, page closed, pad lost): the
    command is zeroed at once (SPEC §5), unlike a deadman release, which ramps at
    the acceleration limit (a reset's travel home goes on).  A plant `fault` stops
    the arms within this tick and, like an e-stop, holds until an operator reset.
    The row logs x_b, ẋ_b, q, q̇ as given: the truth where the plant has it; else
    (x_b, ẋ_b NaN) the observer's estimate of the base and the measured joints
    (docs/columns.md)."""
    if (halt and not s.homing) or fault:  # (a travel home needs no operator)
        s = State(
            s.sc_u,
            s.sc_l,
            s.vs_u,
            s.vs_l,
            s.observer,
            s.held,
            s.hold,
            ZERO if halt else s.prev,
            s.estop or fault,
            s.homing,
            s.home_e0,
            s.home_left,
            s.home_quiet,
            s.home_ready,
        )
    out, s = control_step(p, s, q, dq, defl, cmd)
    _fill_row(row, t, x_b, dx_b, defl, q_log, dq_log, out, cmd)
    return s


@jit
def _applied(v: float) -> float:
    """What the plant applies of a command: a non-finite one is refused (zero)."""
    return v if math.isfinite(v) else 0.0


@jit
def _fill_row(row, t, x_b, dx_b, defl, q, dq, out: TickOutput, cmd: OperatorCommand) -> None:
    if math.isnan(x_b):  # a plant without the truth: what the controllers estimated
        x_b, dx_b = out.xb_est, out.dxb_est
    row[C_T], row[C_X_B], row[C_DX_B], row[C_DEFL] = t, x_b, dx_b, defl
    for i, slot in enumerate((0, 1, 3, 4)):  # u1 u2 l1 l2: the §8.2 block
        row[C_Q + i] = q[slot]
        row[C_DQ + i] = dq[slot]
        row[DQ_CMD + i] = _applied(out.dq[slot])
    row[C_Q3], row[C_DQ3], row[C_CMD3] = q[2], dq[2], _applied(out.dq[2])
    u, lo = out.u, out.l
    row[C_EE], row[C_EE + 1], row[C_EE + 2], row[C_EE + 3] = out.ee
    row[C_CMD], row[C_CMD + 1] = out.v_u
    row[C_CMD + 2], row[C_CMD + 3] = out.v_l
    row[C_DET], row[C_DET + 1] = out.det_u, lo.det
    row[C_DET_JE], row[C_SING] = out.det_je, out.sing_u
    row[C_SIGMA], row[C_SIGMA + 1] = u.sigma, lo.sigma
    row[C_LATCH], row[C_LATCH + 1] = u.latched, lo.latched
    row[C_MISMATCH], row[C_MISMATCH + 1] = u.mismatch, lo.mismatch
    row[C_DEADMAN], row[C_ESTOP] = cmd.deadman, out.estop
    row[C_STALL], row[C_STALL + 1] = u.stalled, lo.stalled
    row[C_SCALE], row[C_FLAGS] = out.scale, out.flags
    row[C_VS], row[C_VS + 1], row[C_RNS] = out.vs_u, out.vs_l, out.rns_singular
    row[C_XB_EST], row[C_XB_EST + 1] = out.xb_est, out.dxb_est
    row[C_HOMING] = out.homing


def command_numbers(cmd: OperatorCommand) -> tuple[float, ...]:
    """An operator command as the six numbers compiled code takes: u_x, u_y, l_x, l_y,
    deadman, estop."""
    return (cmd.u[0], cmd.u[1], cmd.l[0], cmd.l[1], float(cmd.deadman), float(cmd.estop))


@jit
def _command(c) -> OperatorCommand:
    """The inverse of command_numbers."""
    return OperatorCommand((c[0], c[1]), (c[2], c[3]), c[4] != 0.0, c[5] != 0.0)


def tick(
    plant: Plant, ctrl: Controller, cmd: OperatorCommand, t: float, halt: bool, row: np.ndarray
) -> None:
    """One period of the live loop: fills `row` (the §8.2 columns) and writes its
    joint-velocity command to the plant, in one compiled call."""
    plant.prepare()
    _entry("tick", plant.kernel.name)(
        ctrl.p, ctrl.s, plant.kernel_args(), t, command_numbers(cmd), halt, row
    )
    plant.finish()


def warm_tick(plant: Plant, ctrl: Controller, cmd: OperatorCommand, row: np.ndarray) -> None:
    """A throwaway tick on the plant's scratch twin (nothing real is read or moved):
    the live loop runs one just before each real tick to bring its working set back
    into the caches."""
    _entry("tick", plant.kernel.name)(
        ctrl.p, ctrl.s, plant.scratch_args(), 0.0, command_numbers(cmd), False, row
    )


def _entries(kern: PlantKernel) -> tuple[Any, Any]:
    """The compiled entry points of one backend's kernel: (tick, run)."""
    make, read, write = kern.make, kern.read, kern.write

    @jit_inline  # (a call here cost 0.1 µs a tick: 3 % of a replay)
    def one(p: Params, s: State, k, t: float, cmd: OperatorCommand, halt: bool, row) -> State:
        r = read(k)
        s = control_tick(
            p, s, t, r.q, r.dq, r.defl, r.fault, r.x_b, r.dx_b, r.q_log, r.dq_log, cmd, halt, row
        )
        write(k, s.prev)
        return s

    @jit
    def tick_flat(pa, sa, ka, t, c, halt, row) -> None:
        """One tick: flat parameters and state, the kernel's arguments, the command as
        six numbers."""
        s = one(params_from(pa), state_from(sa), make(*ka), t, _command(c), halt, row)
        state_into(s, sa)

    @jit
    def run(pa, sa, ka, times, cmds, halts, k0, dt, out) -> None:
        p, s, k = params_from(pa), state_from(sa), make(*ka)
        n, rows = out.shape[0], times.shape[0]
        r = -1
        cmd = OperatorCommand((0.0, 0.0), (0.0, 0.0), False, False)
        halt = False
        for j in range(n):
            t = (k0 + j) * dt  # session time, as the live loop counts it
            moved = False
            while r + 1 < rows and times[r + 1] <= t + 1e-9:
                r += 1
                moved = True
            if moved:
                cmd = _command(cmds[r])
                halt = halts[r]
            s = one(p, s, k, t, cmd, halt, out[j])
        state_into(s, sa)

    return tick_flat, run


def run_ticks(
    plant: Plant,
    ctrl: Controller,
    times: np.ndarray,
    cmds: np.ndarray,
    halts: np.ndarray,
    out: np.ndarray,
    k0: int = 0,
) -> None:
    """Run len(out) ticks on an active plant without leaving compiled code, the first
    being session tick k0 (a long replay goes in pieces); for a backend with no Python
    between its ticks (`kernel.batch`: the sim).

    The operator's commands are a track: row r of `cmds` (u_x, u_y, l_x, l_y,
    deadman, estop) and of `halts` holds from session time `times[r]` (s) until the
    next row; before the first row the command is neutral."""
    if not plant.kernel.batch:
        raise TypeError(f"run_ticks: the {plant.kernel.name} plant is ticked one at a time")
    n = len(out)
    _check_arrays(times, cmds, halts, out)
    plant.prepare(n)
    _entry("run", plant.kernel.name)(
        ctrl.p, ctrl.s, plant.kernel_args(), times, cmds, halts, k0, ctrl.dt, out
    )
    plant.finish(n)


def _check_arrays(times, cmds, halts, out) -> None:
    """The library trusts its arrays' layout (compiled code indexes them by shape):
    anything else is refused here."""
    for name, a, dtype, shape in (
        ("times", times, np.float64, (len(times),)),
        ("cmds", cmds, np.float64, (len(times), 6)),
        ("halts", halts, np.bool_, (len(times),)),
        ("out", out, np.float64, (len(out), N_COLUMNS)),
    ):
        if not (
            isinstance(a, np.ndarray)
            and a.dtype == dtype
            and a.shape == shape
            and a.flags.c_contiguous
        ):
            raise TypeError(
                f"run_ticks: {name} must be a C-contiguous {np.dtype(dtype)} array of shape {shape}"
            )


LIBRARY = "trep_tick"
_lib: ModuleType | None = None  # the built library, once loaded in this process


def _library() -> ModuleType:
    """The compiled tick: loaded, or built now (once per machine and source version)."""
    global _lib
    if _lib is None:
        _lib = build_library(LIBRARY, "the control tick", _exports)
    return _lib


@functools.cache
def _entry(kind: str, plant: str) -> Any:
    """The library's `tick_<plant>` or `run_<plant>`, looked up once (the live loop
    calls it every period)."""
    return getattr(_library(), f"{kind}_{plant}")


def _exports() -> Exports:
    """Each backend's entry points with arguments of the types its callers pass: its
    kernel's examples, one for each shape it takes (a 2- or 3-link upper arm)."""
    exports: Exports = {}
    ctrl = Controller(ControlConfig(), 0.001)  # (flat arrays: the same types for any model)
    p, s, row, c = ctrl.p, ctrl.s, np.zeros(N_COLUMNS), command_numbers(NEUTRAL)
    for kern in KERNELS:
        tick_flat, run = _entries(kern)
        for ka in kern.examples():
            exports.setdefault(f"tick_{kern.name}", (tick_flat, []))[1].append(
                (p, s, ka, 0.0, c, False, row)
            )
            if kern.batch:
                one, track = np.zeros(1), np.zeros((1, 6))
                args = (p, s, ka, one, track, one.astype(bool), 0, 0.001, np.zeros((1, N_COLUMNS)))
                exports.setdefault(f"run_{kern.name}", (run, []))[1].append(args)
    return exports


def warm_up() -> float:
    """Load the compiled tick and the plants' library now, building them if this machine
    has not (once per source version): never inside the first tick of a loop.  Returns
    the seconds it took."""
    t0 = time.perf_counter()
    _library()
    plant_libraries()
    return time.perf_counter() - t0
