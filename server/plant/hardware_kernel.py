"""The hardware plant's compiled read and write (SPEC §3): the I/O box's counts and codes
to SI and back, and the joint speeds estimated from the counts as on the sim; the kernel
HardwarePlant.kernel_args() builds."""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np

from server.jit import Exports, jit
from server.jit.codec import flat_into, offset, size, unflat
from server.plant.base import FAULT_NONFINITE, HOME, KernelReading, first_nonfinite
from server.plant.calibration import HwCal
from server.plant.protocol import ADC_MAX, DAC_MAX
from server.plant.sensors import ENC_STATE, VELOCITY_ALPHA, encoder_velocity

R_FAULT = offset(KernelReading, "fault")


class HwKernel(NamedTuple):
    held: np.ndarray  # the newest reading, a flat KernelReading (take_status writes it)
    cal: np.ndarray  # a flat HwCal
    dac: np.ndarray  # the command's D/A codes (hw_write writes them)
    refused: np.ndarray  # a non-finite command refused: FAULT_NONFINITE, joint slot + 1


@jit
def hw_kernel(held, cal, dac, refused) -> HwKernel:
    return HwKernel(held, cal, dac, refused)


@jit
def hw_read(k: HwKernel) -> KernelReading:
    """The newest status, held until the next (a late packet is ridden through)."""
    return unflat(k.held, 0, KernelReading)


@jit
def dac_code(c: HwCal, dq: float, j: int) -> float:
    """A joint-velocity command as the D/A converter's code (volts limited); never a
    voltage for a non-finite command (max/min would pass a NaN as a limit)."""
    if not math.isfinite(dq):
        return 0.0
    volts = max(-c.limit_volts, min(c.limit_volts, dq * c.volts_per_rad_s[j]))
    return np.rint(volts / c.full_scale_volts * DAC_MAX) + 0.0


@jit
def hw_write(k: HwKernel, dq) -> None:
    bad = first_nonfinite(dq)
    if bad >= 0:  # every command zeroed, the fault latched (finish reports it)
        k.dac[:] = 0.0
        if k.refused[0] == 0.0:
            k.refused[0], k.refused[1] = FAULT_NONFINITE, bad + 1
        return
    c = unflat(k.cal, 0, HwCal)
    k.dac[0], k.dac[1] = dac_code(c, dq[0], 0), dac_code(c, dq[1], 1)  # (the slots: no u3)
    k.dac[2], k.dac[3] = dac_code(c, dq[3], 2), dac_code(c, dq[4], 3)


@jit
def take_status(cal, enc_state, held, counts, adc: float, dt: float) -> None:
    """One status packet's encoder counts and strain-gauge code into `held`, the joint
    speeds estimated from the counts as on the sim (sensors.encoder_velocity)."""
    c = unflat(cal, 0, HwCal)
    q4 = (
        HOME[0] + (counts[0] - c.home_counts[0]) / c.counts_per_rad[0],
        HOME[1] + (counts[1] - c.home_counts[1]) / c.counts_per_rad[1],
        HOME[0] + (counts[2] - c.home_counts[2]) / c.counts_per_rad[2],
        HOME[1] + (counts[3] - c.home_counts[3]) / c.counts_per_rad[3],
    )
    q = (q4[0], q4[1], 0.0, q4[2], q4[3])
    v = encoder_velocity(enc_state, q, dt, VELOCITY_ALPHA)
    defl = (adc / (ADC_MAX + 1) * c.adc_volts - c.zero_volts) / c.volts_per_metre
    fault = held[R_FAULT] != 0.0
    flat_into(KernelReading(q, v, defl, fault, np.nan, np.nan, q, v), held, 0)


def examples() -> list[tuple[Any, ...]]:
    return [(np.zeros(size(KernelReading)), np.zeros(size(HwCal)), np.zeros(4), np.zeros(2))]


def library_exports() -> Exports:
    """The codec and speed estimate, for the hardware's Python side (plant/kernels.py)."""
    z = np.zeros
    example = (z(size(HwCal)), z(ENC_STATE), z(size(KernelReading)), z(4), 0.0, 0.0)
    return {"take_status": (take_status, [example])}
