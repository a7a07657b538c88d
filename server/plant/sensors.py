"""Sensor models of SPEC §2.4: encoders and the strain gauge on the beam.

Parameters come from the <custom> numerics of the MJCF file, so a researcher edits
one file.  Noise comes from a seeded generator: the same seed gives the same run.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import mujoco
import numpy as np

from server.errors import PlantError
from server.jit import jit


def model_numeric(model: mujoco.MjModel, name: str) -> float:
    """A scalar <numeric> from the model file, or a PlantError naming what is missing."""
    try:
        data = model.numeric(name).data
    except KeyError:
        raise PlantError(
            f'model file lacks <numeric name="{name}"> in its <custom> section'
        ) from None
    if len(data) != 1 or not math.isfinite(float(data[0])):
        raise PlantError(f"model numeric '{name}' must be one finite number, got {list(data)}")
    return float(data[0])


@dataclass(frozen=True)
class SensorParams:
    encoder_counts_per_rev: float = 200_000
    strain_noise_sigma: float = 1e-5  # m
    strain_filter_hz: float = 100.0
    strain_adc_bits: int = 12
    strain_range: float = 0.01  # ± m

    @classmethod
    def from_model(cls, model: mujoco.MjModel) -> SensorParams:
        p = cls(
            encoder_counts_per_rev=model_numeric(model, "encoder_counts_per_rev"),
            strain_noise_sigma=model_numeric(model, "strain_noise_sigma"),
            strain_filter_hz=model_numeric(model, "strain_filter_hz"),
            strain_adc_bits=int(model_numeric(model, "strain_adc_bits")),
            strain_range=model_numeric(model, "strain_range"),
        )
        for name in ("encoder_counts_per_rev", "strain_filter_hz", "strain_range"):
            if getattr(p, name) <= 0:
                raise PlantError(f"model numeric '{name}' must be > 0")
        if p.strain_noise_sigma < 0:
            raise PlantError("model numeric 'strain_noise_sigma' must be >= 0")
        if not 2 <= p.strain_adc_bits <= 24:
            raise PlantError("model numeric 'strain_adc_bits' must be within 2..24")
        return p

    @property
    def encoder_quantum(self) -> float:
        return 2.0 * math.pi / self.encoder_counts_per_rev

    @property
    def adc_lsb(self) -> float:
        return 2.0 * self.strain_range / (1 << self.strain_adc_bits)


class Encoders:
    """Joint angles quantised to whole counts."""

    def __init__(self, params: SensorParams) -> None:
        self._quantum = params.encoder_quantum

    def counts(self, q: Sequence[float]) -> list[int]:
        k = self._quantum
        return [round(x / k) for x in q]

    def measure(self, q: Sequence[float]) -> tuple[float, ...]:
        return tuple(encode(x, self._quantum) for x in q)


@jit
def encode(q: float, quantum: float) -> float:
    """An angle as the encoder reports it: whole counts (round half to even; + 0.0
    makes a count of -0 a plain 0, as an integer count would be)."""
    return (np.rint(q / quantum) + 0.0) * quantum


# Joint speeds from encoder counts (SPEC §2.4: controllers see measured signals only),
# the same arithmetic on every plant: a count difference over the time between two
# readings, lightly smoothed (one count a millisecond is 0.03 rad/s).
VELOCITY_ALPHA = 0.5
ENC_STATE = 11  # previous angles (5 slots), the estimate (5), 1 once a first reading was seen


@jit
def encoder_velocity(state: np.ndarray, q, dt: float, alpha: float):
    """The joint-speed estimate after reading angles `q` (the joint slots u1 u2 u3 l1
    l2, control/limits.py) a time `dt` after the last reading; `state` (ENC_STATE
    floats) carries what it needs and is updated."""
    if state[10] == 0.0 or dt <= 0.0:
        if state[10] == 0.0:
            for i in range(5):
                state[i] = q[i]
                state[5 + i] = 0.0
            state[10] = 1.0
        return (state[5], state[6], state[7], state[8], state[9])
    for i in range(5):
        v = alpha * (q[i] - state[i]) / dt + (1.0 - alpha) * state[5 + i]
        state[i] = q[i]
        state[5 + i] = v
    return (state[5], state[6], state[7], state[8], state[9])


Slots = tuple[float, float, float, float, float]  # the joint slots u1 u2 u3 l1 l2


class Sensing(NamedTuple):
    """How a robot's sensors and drives differ from what the host believes of them (SPEC
    §14: the I/O box's true calibration against the host's), as the sim plays them, in
    SI: encoders read home + offset + (q − home)·scale; the gauge reads gain·x_b + zero
    + drift·t; a joint's servo runs at gain·command + offset."""

    enc_scale: Slots
    enc_offset: Slots  # rad
    gauge_gain: float
    gauge_zero: float  # m
    gauge_drift: float  # m/s
    dac_gain: Slots
    dac_offset: Slots  # rad/s


EXACT = Sensing((1.0,) * 5, (0.0,) * 5, 1.0, 0.0, 0.0, (1.0,) * 5, (0.0,) * 5)


@jit
def gauge_sees(s: Sensing, x_b: float, t: float) -> float:
    """The base deflection as the gauge, calibrated as the host believes, reads it at
    time `t` (s since the plant was activated), before its noise, filter and ADC."""
    return s.gauge_gain * x_b + s.gauge_zero + s.gauge_drift * t


class GaugeParams(NamedTuple):
    alpha: float  # the amplifier filter's step, 1 - exp(-2π f dt)
    lsb: float  # ADC step, m
    code_min: float
    code_max: float


@jit
def gauge_read(g: GaugeParams, gs: np.ndarray, noise: np.ndarray, x: float) -> float:
    """One reading of x_b: noise → filter → ADC.  `gs` holds the filter output and the
    index of the next noise sample; both advance."""
    i = int(gs[1])
    y = gs[0] + g.alpha * (x + noise[i] - gs[0])
    gs[0] = y
    gs[1] = i + 1
    code = min(max(np.rint(y / g.lsb) + 0.0, g.code_min), g.code_max)  # + 0.0: no -0 code
    return code * g.lsb


class StrainGauge:
    """x_b + white noise → first-order amplifier filter → 12-bit ADC over ±range."""

    _BLOCK = 4096

    def __init__(self, params: SensorParams, dt: float, rng: np.random.Generator) -> None:
        self._sigma = params.strain_noise_sigma
        half = 1 << (params.strain_adc_bits - 1)
        self.params = GaugeParams(
            1.0 - math.exp(-2.0 * math.pi * params.strain_filter_hz * dt),
            params.adc_lsb,
            float(-half),
            float(half - 1),
        )
        self._rng = rng
        self.noise = np.zeros(0)
        self.state = np.zeros(2)  # filter output, index of the next noise sample

    def reset(self, x: float) -> None:
        """Start the filter settled on x (the amplifier has been on for a while)."""
        self.state[0] = x

    def reserve(self, n: int) -> None:
        """Make sure the next n readings have their noise drawn.  Drawn in order from
        one generator, the samples are the same whatever the block sizes."""
        i = int(self.state[1])
        left = len(self.noise) - i
        if left >= n:
            return
        fresh = self._rng.standard_normal(max(n - left, self._BLOCK)) * self._sigma
        self.noise = np.concatenate((self.noise[i:], fresh))
        self.state[1] = 0.0

    def measure(self, x: float) -> float:
        self.reserve(1)
        return gauge_read(self.params, self.state, self.noise, x)
