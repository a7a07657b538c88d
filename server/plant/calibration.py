"""The testbed's calibration (counts and codes ↔ SI), validated; shared by the
hardware backend and the I/O-box emulator.  A bad or missing value is named."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Annotated, NamedTuple

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from server.errors import PlantError, problems
from server.jit.codec import flat
from server.plant.base import HOME
from server.plant.protocol import ADC_MAX, DAC_MAX

DEFAULT_CALIBRATION = Path(__file__).with_name("calibration.toml")

Pos = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]
Finite = Annotated[float, Field(allow_inf_nan=False)]
Count = Annotated[int, Field(ge=-(2**31), lt=2**31)]


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Encoders(_Section):
    counts_per_rad: tuple[Pos, Pos, Pos, Pos]
    home_counts: tuple[Count, Count, Count, Count]


class Strain(_Section):
    volts_per_metre: Pos
    zero_volts: Finite
    adc_volts: Pos


class Dac(_Section):
    volts_per_rad_s: Pos
    full_scale_volts: Pos
    limit_volts: Pos

    @model_validator(mode="after")
    def _limit_within_scale(self) -> Dac:
        if self.limit_volts > self.full_scale_volts:
            raise ValueError("limit_volts must not exceed full_scale_volts")
        return self


class Link(_Section):
    watchdog_ms: Annotated[int, Field(ge=5, le=1000)]
    fault_after_ms: Annotated[int, Field(ge=2, le=1000)]
    connect_timeout_s: Annotated[float, Field(gt=0.0, le=60.0)] = 2.0

    @model_validator(mode="after")
    def _fault_before_watchdog(self) -> Link:
        if self.fault_after_ms >= self.watchdog_ms:
            raise ValueError("fault_after_ms must be shorter than watchdog_ms")
        return self


class Calibration(_Section):
    encoders: Encoders
    strain: Strain
    dac: Dac
    link: Link

    # -- the box's direction (SI → counts, codes: the emulator); the hardware's direction
    # is compiled (plant/hardware.py), from `flat()`

    def counts(self, q: tuple[float, ...]) -> tuple[int, int, int, int]:
        e = self.encoders
        home = (*HOME, *HOME)
        return tuple(  # type: ignore[return-value]
            h + round((x - q0) * k)
            for x, q0, k, h in zip(q, home, e.counts_per_rad, e.home_counts, strict=True)
        )

    def adc_code(self, defl: float) -> int:
        s = self.strain
        code = round((s.zero_volts + s.volts_per_metre * defl) / s.adc_volts * (ADC_MAX + 1))
        return max(-(ADC_MAX + 1), min(ADC_MAX, code))

    def velocity(self, code: int) -> float:
        d = self.dac
        return code / DAC_MAX * d.full_scale_volts / d.volts_per_rad_s

    def flat(self) -> np.ndarray:
        """The hardware's direction (counts, codes → SI) as its compiled code reads it
        (plant/hardware.py HwCal)."""
        e, s, d = self.encoders, self.strain, self.dac
        return flat(HwCal(tuple(float(h) for h in e.home_counts), e.counts_per_rad,
                          s.adc_volts, s.zero_volts, s.volts_per_metre, d.limit_volts,
                          d.volts_per_rad_s, d.full_scale_volts))  # fmt: skip


class HwCal(NamedTuple):
    """A calibration's hardware direction, for compiled code."""

    home_counts: tuple[float, float, float, float]
    counts_per_rad: tuple[float, float, float, float]
    adc_volts: float
    zero_volts: float
    volts_per_metre: float
    limit_volts: float
    volts_per_rad_s: float
    full_scale_volts: float


def load_calibration(path: Path = DEFAULT_CALIBRATION) -> Calibration:
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise PlantError(f"cannot read calibration file {path}: {exc.strerror}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise PlantError(f"calibration file {path} is not valid TOML: {exc}") from None
    try:
        cal = Calibration.model_validate(data)
    except ValidationError as exc:
        raise PlantError(f"calibration file {path}: {problems(exc, whole='file')}") from None
    for k in cal.encoders.counts_per_rad:
        if not math.isfinite(k):  # pragma: no cover - pydantic refuses these already
            raise PlantError(f"calibration file {path}: encoders.counts_per_rad must be finite")
    return cal
