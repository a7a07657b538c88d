"""The control tick (SPEC §11): read → controllers → limits → write → row.

Compiled once per machine ahead of time (server/jit.py: numba's code generation,
loaded without numba) and run the same way everywhere:
- `_sim_tick` is one tick on the sim plant without leaving compiled code: its
  sensors (`sim_read`), `control_tick` (controllers, limits, the §8.2 row), its
  servos and physics (`sim_write`).  The live loop on the sim plant (`tick`) and
  every replay (`run_sim`: headless, `trep compare`, the experiments) run it, so a
  recording replayed through its preset gives every column to the last bit.
- `tick_io` is the live loop's tick on any other plant (the hardware): the plant's
  read, the compiled `control_tick`, the plant's write.  On the sim plant it gives
  the same rows bit for bit (tested: tests/control/test_tick.py).

The entry points from Python (`_run`, `_sim_tick_flat`, `_tick_flat`) are called
through the built library (`_library`), never through numba's dispatcher: a replay
loads it in a millisecond where numba's import and first use take 0.4 s.
"""

from __future__ import annotations

import logging
import math
import time
from types import ModuleType

import numpy as np

from server.control.config import ControlConfig, Params, State, params_from, state_from, state_into
from server.control.controller import Controller, TickOutput, control_step
from server.control.gamepad import NEUTRAL, OperatorCommand
from server.control.limits import ZERO, Joints, as_slots
from server.control.modelcheck import analytic_model
from server.control.modes import DEFAULT_PRESET, preset
from server.jit import Exports, build_library, jit, jit_inline
from server.plant.base import Plant
from server.plant.sim import (
    DEFAULT_MODEL,
    REDUNDANT_MODEL,
    SimConfig,
    SimKernel,
    SimPlant,
    kernel_from,
    sim_read,
    sim_write,
)
from server.signals import ROW_COLUMNS

log = logging.getLogger(__name__)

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
        s = State(s.sc_u, s.sc_l, s.vs_u, s.vs_l, s.observer, ZERO if halt else s.prev,
                  s.estop or fault, s.homing, s.home_e0, s.home_left)  # fmt: skip
    out, s = control_step(p, s, q, dq, defl, cmd)
    _fill_row(row, t, x_b, dx_b, defl, q_log, dq_log, out, cmd)
    return s


@jit
def _fill_row(row, t, x_b, dx_b, defl, q, dq, out: TickOutput, cmd: OperatorCommand) -> None:
    if math.isnan(x_b):  # a plant without the truth: what the controllers estimated
        x_b, dx_b = out.xb_est, out.dxb_est
    row[C_T], row[C_X_B], row[C_DX_B], row[C_DEFL] = t, x_b, dx_b, defl
    for i, slot in enumerate((0, 1, 3, 4)):  # u1 u2 l1 l2: the §8.2 block
        row[C_Q + i] = q[slot]
        row[C_DQ + i] = dq[slot]
        row[DQ_CMD + i] = out.dq[slot]
    row[C_Q3], row[C_DQ3], row[C_CMD3] = q[2], dq[2], out.dq[2]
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


@jit
def _command_out(dq: Joints, cmd: np.ndarray) -> None:
    """The joint slots' command in the plant's joint order (u3 only if it has one)."""
    if cmd.shape[0] == 5:
        cmd[0], cmd[1], cmd[2], cmd[3], cmd[4] = dq
    else:
        cmd[0], cmd[1], cmd[2], cmd[3] = dq[0], dq[1], dq[3], dq[4]


def command_numbers(cmd: OperatorCommand) -> tuple[float, ...]:
    """An operator command as the six numbers compiled code takes: u_x, u_y, l_x, l_y,
    deadman, estop."""
    return (cmd.u[0], cmd.u[1], cmd.l[0], cmd.l[1], float(cmd.deadman), float(cmd.estop))


@jit
def _command(c) -> OperatorCommand:
    """The inverse of command_numbers."""
    return OperatorCommand((c[0], c[1]), (c[2], c[3]), c[4] != 0.0, c[5] != 0.0)


@jit
def _tick_flat(pa, sa, t, q, dq, defl, fault, x_b, dx_b, q_log, dq_log, c, halt, row,
               cmd_out) -> None:  # fmt: skip
    """control_tick with the controllers' parameters and state as flat arrays, the
    command as six numbers and the joints in the plant's order: what the live loop
    hands over every tick.  The plant's command comes back in `cmd_out`."""
    s = control_tick(params_from(pa), state_from(sa), t, as_slots(q), as_slots(dq), defl,
                     fault, x_b, dx_b, as_slots(q_log), as_slots(dq_log), _command(c), halt,
                     row)  # fmt: skip
    state_into(s, sa)
    _command_out(s.prev, cmd_out)


def tick(
    plant: Plant, ctrl: Controller, cmd: OperatorCommand, t: float, halt: bool, row: np.ndarray
) -> None:
    """One period of the live loop: fills `row` (the §8.2 columns) and writes its
    joint-velocity command to the plant.  On the sim plant the whole tick is one
    compiled call, the replays' own per-tick code; any other plant is read and
    written through its interface around the compiled controllers (`tick_io`)."""
    if not isinstance(plant, SimPlant):
        tick_io(plant, ctrl, cmd, t, halt, row)
        return
    plant.gauge.reserve(1)
    t_before = plant.data.time
    _library().sim_tick(ctrl.p, ctrl.s, plant.kernel_args(), plant.gauge.noise, t,
                       command_numbers(cmd), halt, row)  # fmt: skip
    plant.check_advanced(t_before)


def tick_io(
    plant: Plant, ctrl: Controller, cmd: OperatorCommand, t: float, halt: bool, row: np.ndarray
) -> None:
    """`tick` through the plant interface: read, the compiled controllers, write."""
    r = plant.read()
    fault = bool(plant.diagnostics()[0])
    if fault and not ctrl.estop:
        log.error("plant fault %d: arms stopped; reset once the plant answers",
                  plant.diagnostics()[0])  # fmt: skip
    tr = r.truth
    if tr is not None:
        x_b, dx_b, q_log, dq_log = tr.x_b, tr.dx_b, tr.q, tr.dq
    else:  # no truth (the hardware): the log's base state is the observer's estimate
        x_b, dx_b, q_log, dq_log = math.nan, math.nan, r.q, r.dq
    out = ctrl.cmd
    lib = _library()
    entry = lib.tick_4 if len(r.q) == 4 else lib.tick_5
    entry(ctrl.p, ctrl.s, t, r.q, r.dq, r.defl, fault, x_b, dx_b, q_log, dq_log,
          command_numbers(cmd), halt, row, out)  # fmt: skip
    plant.write(out)


@jit_inline  # (a call here cost 0.1 µs a tick: 3 % of a replay)
def _sim_tick(p: Params, s: State, k: SimKernel, noise, t, cmd, halt, row) -> State:
    """One tick on the sim plant: its sensors, control_tick, its servos and physics (the
    sim has no plant faults)."""
    q, dq, defl, x_b, dx_b, q_true, dq_true = sim_read(k, noise)
    s = control_tick(p, s, t, q, dq, defl, False, x_b, dx_b, q_true, dq_true, cmd, halt, row)
    sim_write(k, s.prev)
    return s


@jit
def _sim_tick_flat(pa, sa, ka, noise, t, c, halt, row) -> None:
    """_sim_tick as the live loop calls it: flat parameters and state, the kernel's
    arguments, the command as six numbers."""
    s = _sim_tick(params_from(pa), state_from(sa), kernel_from(*ka), noise, t, _command(c),
                  halt, row)  # fmt: skip
    state_into(s, sa)


@jit
def _run(pa, sa, ka, noise, times, cmds, halts, k0, dt, out) -> None:
    p, s, k = params_from(pa), state_from(sa), kernel_from(*ka)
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
        s = _sim_tick(p, s, k, noise, t, cmd, halt, out[j])
    state_into(s, sa)


def run_sim(
    plant: SimPlant,
    ctrl: Controller,
    times: np.ndarray,
    cmds: np.ndarray,
    halts: np.ndarray,
    out: np.ndarray,
    k0: int = 0,
) -> None:
    """Run len(out) ticks on an active sim plant without leaving compiled code, the
    first being session tick k0 (a long replay goes in pieces).

    The operator's commands are a track: row r of `cmds` (u_x, u_y, l_x, l_y,
    deadman, estop) and of `halts` holds from session time `times[r]` (s) until the
    next row; before the first row the command is neutral."""
    n = len(out)
    _check_arrays(times, cmds, halts, out)
    plant.gauge.reserve(n)
    t_before = plant.data.time
    _library().run(ctrl.p, ctrl.s, plant.kernel_args(), plant.gauge.noise, times, cmds,
                   halts, k0, ctrl.dt, out)  # fmt: skip
    plant.check_advanced(t_before, n)


def _check_arrays(times, cmds, halts, out) -> None:
    """The library trusts its arrays' layout (compiled code indexes them by shape):
    anything else is refused here."""
    for name, a, dtype, shape in (("times", times, np.float64, (len(times),)),
                                  ("cmds", cmds, np.float64, (len(times), 6)),
                                  ("halts", halts, np.bool_, (len(times),)),
                                  ("out", out, np.float64, (len(out), N_COLUMNS))):  # fmt: skip
        if not (isinstance(a, np.ndarray) and a.dtype == dtype and a.shape == shape
                and a.flags.c_contiguous):  # fmt: skip
            raise TypeError(f"run_sim: {name} must be a C-contiguous {np.dtype(dtype)} array "
                            f"of shape {shape}")  # fmt: skip


LIBRARY = "trep_tick"
_lib: ModuleType | None = None  # the built library, once loaded in this process


def _library() -> ModuleType:
    """The compiled tick: loaded, or built now (once per machine and source version)."""
    global _lib
    if _lib is None:
        _lib = build_library(LIBRARY, "the control tick", _exports)
    return _lib


def _exports() -> Exports:
    """Each entry point with arguments of the types its callers pass, on throwaway sim
    plants of both shapes (2- and 3-link upper arm: a joints tuple's length is part of
    `_tick_flat`'s type; the others take arrays)."""
    exports: Exports = {}

    def add(name: str, fn: object, *args: object) -> None:
        exports.setdefault(name, (fn, []))[1].append(args)

    for path in (DEFAULT_MODEL, REDUNDANT_MODEL):
        plant = SimPlant(SimConfig(model_path=path))
        plant.configure()
        plant.activate()
        n = plant.links_u
        cfg = ControlConfig(links_u=n, **preset(DEFAULT_PRESET[n], n))
        ctrl = analytic_model(plant.model).controller(cfg, plant.control_dt)
        p, s, row, c = ctrl.p, ctrl.s, np.zeros(N_COLUMNS), command_numbers(NEUTRAL)
        q = tuple(float(x) for x in plant.data.qpos[1:])
        ka, noise = plant.kernel_args(), plant.gauge.noise
        add(f"tick_{len(q)}", _tick_flat, p, s, 0.0, q, q, 0.0, False, 0.0, 0.0, q, q, c, False,
            row, ctrl.cmd)  # fmt: skip
        add("sim_tick", _sim_tick_flat, p, s, ka, noise, 0.0, c, False, row)
        one = np.zeros(1)
        add("run", _run, p, s, ka, noise, one, np.zeros((1, 6)), one.astype(bool), 0, ctrl.dt,
            np.zeros((1, N_COLUMNS)))  # fmt: skip
    return exports


def warm_up() -> float:
    """Load the compiled tick now, building it if this machine has not (once per source
    version): never inside the first tick of a loop.  Returns the seconds it took."""
    t0 = time.perf_counter()
    _library()
    return time.perf_counter() - t0
