"""Sensor models of SPEC §2.4: encoders and the strain gauge on the beam.

Parameters come from the <custom> numerics of the MJCF file, so a researcher edits
one file.  Noise comes from a seeded generator: the same seed gives the same run.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import mujoco
import numpy as np

from server.errors import PlantError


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
        k = self._quantum
        return tuple(round(x / k) * k for x in q)


class StrainGauge:
    """x_b + white noise → first-order amplifier filter → 12-bit ADC over ±range."""

    _BLOCK = 4096

    def __init__(self, params: SensorParams, dt: float, rng: np.random.Generator) -> None:
        self._sigma = params.strain_noise_sigma
        self._alpha = 1.0 - math.exp(-2.0 * math.pi * params.strain_filter_hz * dt)
        self._lsb = params.adc_lsb
        half = 1 << (params.strain_adc_bits - 1)
        self._code_min, self._code_max = -half, half - 1
        self._rng = rng
        self._noise = np.empty(0)
        self._i = 0
        self._y = 0.0

    def reset(self, x: float) -> None:
        """Start the filter settled on x (the amplifier has been on for a while)."""
        self._y = x

    def measure(self, x: float) -> float:
        if self._i >= len(self._noise):
            # Drawing in blocks keeps the per-tick cost to one index.
            self._noise = (self._rng.standard_normal(self._BLOCK) * self._sigma).tolist()
            self._i = 0
        self._y += self._alpha * (x + self._noise[self._i] - self._y)
        self._i += 1
        code = min(max(round(self._y / self._lsb), self._code_min), self._code_max)
        return code * self._lsb
