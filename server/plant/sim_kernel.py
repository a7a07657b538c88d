"""The sim plant's compiled read and write (SPEC §2.4 sensors on MuJoCo's physics):
the kernel SimPlant.kernel_args() builds, the tick's sensor read and its servo write
with a control period of physics, called through mj_step's address."""

from __future__ import annotations

import ctypes
from pathlib import Path
from typing import Any, NamedTuple

import mujoco
import numpy as np

from server.errors import PlantError
from server.jit import jit, on_numba
from server.plant.base import FAULT_NONFINITE, HOME, KernelReading, first_nonfinite
from server.plant.sensors import (
    VELOCITY_ALPHA,
    GaugeParams,
    Sensing,
    encode,
    encoder_velocity,
    gauge_read,
    gauge_sees,
)


def _libmujoco() -> ctypes.CDLL:
    found = sorted(Path(mujoco.__file__).parent.glob("libmujoco.so*"))
    if not found:
        raise PlantError(f"no libmujoco shared library beside {mujoco.__file__}")
    return ctypes.CDLL(str(found[0]))


# void mj_step(const mjModel* m, mjData* d): its address, passed into compiled code as a
# number at every call (an address baked into the code would not survive the compile
# cache: the library loads elsewhere in the next process).
_LIBMUJOCO = _libmujoco()
MJ_STEP = ctypes.cast(_LIBMUJOCO.mj_step, ctypes.c_void_p).value


_call_void_pp: Any = None  # compiled code only: the intrinsic below, once numba is imported


@on_numba
def _intrinsics(numba: Any) -> None:
    global _call_void_pp
    import llvmlite.ir
    from numba.extending import intrinsic

    @intrinsic
    def _call_void_pp(typingctx, fn, a, b):
        """fn(a, b) for the C function `void fn(void*, void*)` at address fn (all
        integers).  A plain number crosses from Python in well under a microsecond;
        numba's own first-class function argument costs ~20 µs to type at every call."""
        if not all(isinstance(x, numba.types.Integer) for x in (fn, a, b)):
            return None

        def codegen(context, builder, sig, args):
            word = context.get_value_type(numba.types.intp)
            fnty = llvmlite.ir.FunctionType(llvmlite.ir.VoidType(), [word, word])
            builder.call(builder.inttoptr(args[0], fnty.as_pointer()), [args[1], args[2]])
            return context.get_dummy_value()

        return numba.types.void(fn, a, b), codegen


class SimKernel(NamedTuple):
    step: int  # MJ_STEP
    model: int  # mjModel*
    data: int  # mjData*
    nsub: int  # physics steps per control tick
    qpos: np.ndarray
    qvel: np.ndarray
    ctrl: np.ndarray
    quantum: float  # encoder count, rad
    gauge: GaugeParams
    gauge_state: np.ndarray
    enc_state: np.ndarray  # the joint-speed estimate's (sensors.encoder_velocity)
    dt: float  # control period, s
    fault: np.ndarray  # FAULT_NONFINITE and the joint slot + 1, once a command is refused
    sense: Sensing  # the sensors' and drives' errors against the host's belief (§14)
    clock: np.ndarray  # [s since activate]: the gauge zero's drift
    noise: np.ndarray  # the gauge's noise samples (gauge_state[1] is the next one's index)


@jit
def sim_kernel(
    step,
    model,
    data,
    nsub,
    qpos,
    qvel,
    ctrl,
    quantum,
    g,
    gauge_state,
    enc_state,
    dt,
    fault,
    s,
    clock,
    noise,
) -> SimKernel:
    """The kernel, built in compiled code from SimPlant.kernel_args()."""
    gauge = GaugeParams(g[0], g[1], g[2], g[3])
    sense = Sensing(s[0], s[1], s[2], s[3], s[4], s[5], s[6])
    return SimKernel(
        step,
        model,
        data,
        nsub,
        qpos,
        qvel,
        ctrl,
        quantum,
        gauge,
        gauge_state,
        enc_state,
        dt,
        fault,
        sense,
        clock,
        noise,
    )


_HOME_U1 = HOME[0]  # the encoders' scale acts about home


@jit
def _seen(q: float, home: float, s: Sensing, i: int) -> float:
    """A joint's angle as its encoder, zeroed and scaled as the host believes, says it."""
    return home + s.enc_offset[i] + (q - home) * s.enc_scale[i]


@jit
def sim_read(k: SimKernel) -> KernelReading:
    """The sensors at the start of a tick (encoder angles, joint velocities from the
    encoders, the gauge), and the truth for the log; in joint slots (u1 u2 u3 l1 l2;
    u3 is 0 on a 2-link upper arm)."""
    qp, qv = k.qpos, k.qvel
    if qp.shape[0] == 6:
        q_true = (qp[1], qp[2], qp[3], qp[4], qp[5])
        dq_true = (qv[1], qv[2], qv[3], qv[4], qv[5])
    else:
        q_true = (qp[1], qp[2], 0.0, qp[3], qp[4])
        dq_true = (qv[1], qv[2], 0.0, qv[3], qv[4])
    c, s = k.quantum, k.sense
    q = (
        encode(_seen(q_true[0], _HOME_U1, s, 0), c),
        encode(_seen(q_true[1], 0.0, s, 1), c),
        encode(_seen(q_true[2], 0.0, s, 2), c),
        encode(_seen(q_true[3], _HOME_U1, s, 3), c),
        encode(_seen(q_true[4], 0.0, s, 4), c),
    )
    dq = encoder_velocity(k.enc_state, q, k.dt, VELOCITY_ALPHA)  # as the hardware plant does
    defl = gauge_read(k.gauge, k.gauge_state, k.noise, gauge_sees(s, qp[0], k.clock[0]))
    return KernelReading(q, dq, defl, k.fault[0] != 0.0, qp[0], qv[0], q_true, dq_true)


@jit
def sim_write(k: SimKernel, dq) -> None:
    """The tick's joint-velocity command (joint slots) to the servos, then one control
    period of physics.  A non-finite command zeroes every servo and latches the fault."""
    c = k.ctrl
    bad = first_nonfinite(dq)
    if bad >= 0 and k.fault[0] == 0.0:
        k.fault[0], k.fault[1] = FAULT_NONFINITE, bad + 1
    if k.fault[0] != 0.0:  # latched until clear_faults (an operator's reset)
        c[:] = 0.0
    else:
        g, o = k.sense.dac_gain, k.sense.dac_offset
        if c.shape[0] == 5:
            for i in range(5):
                c[i] = g[i] * dq[i] + o[i]
        else:
            for j, i in enumerate((0, 1, 3, 4)):
                c[j] = g[i] * dq[i] + o[i]
    k.clock[0] += k.dt
    for _ in range(k.nsub):
        _call_void_pp(k.step, k.model, k.data)
