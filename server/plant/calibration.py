"""The testbed's calibration (counts and codes ↔ SI), validated; shared by the
hardware backend and the I/O-box emulator.  A bad or missing value is named."""

from __future__ import annotations

import math
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, NamedTuple

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from server.errors import PlantError, problems
from server.jit.codec import flat
from server.plant.base import HOME
from server.plant.protocol import ADC_MAX, DAC_MAX
from server.plant.sensors import Sensing

DEFAULT_CALIBRATION = Path(__file__).with_name("calibration.toml")
TESTBED_LIKE_CALIBRATION = Path(__file__).with_name("testbed-like.toml")  # SPEC §14
SHIPPED_CALIBRATIONS = {"default": DEFAULT_CALIBRATION, "testbed-like": TESTBED_LIKE_CALIBRATION}


def resolve_calibration(name: str | Path) -> Path:
    """A shipped calibration's name, or a file's path (load_calibration names a bad one)."""
    return SHIPPED_CALIBRATIONS.get(str(name), Path(name))


Pos = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]
Finite = Annotated[float, Field(allow_inf_nan=False)]
Count = Annotated[int, Field(ge=-(2**31), lt=2**31)]


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Encoders(_Section):
    counts_per_rad: tuple[Pos, Pos, Pos, Pos]
    home_counts: tuple[Count, Count, Count, Count]


Four = tuple[Pos, Pos, Pos, Pos]


class Strain(_Section):
    volts_per_metre: Pos
    zero_volts: Finite
    adc_volts: Pos
    # The box's side only (the emulated testbed, SPEC §14): the zero's drift.
    drift_volts_per_min: Finite = 0.0


class Dac(_Section):
    volts_per_rad_s: Pos
    full_scale_volts: Pos
    limit_volts: Pos
    # Per joint (u1 u2 l1 l2), the D/A's volts out per volt asked: on the host, the
    # measured gain it divides out; on the emulated box, the true one (SPEC §14).
    gain: Four = (1.0, 1.0, 1.0, 1.0)
    # The box's side only: the D/A's output at code 0, volts.
    offset_volts: tuple[Finite, Finite, Finite, Finite] = (0.0, 0.0, 0.0, 0.0)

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

    def adc_code(self, defl: float, t: float = 0.0) -> int:
        """The gauge's code for a deflection at box time `t` (s): its zero drifts."""
        s = self.strain
        volts = s.zero_volts + s.drift_volts_per_min * t / 60.0 + s.volts_per_metre * defl
        code = round(volts / s.adc_volts * (ADC_MAX + 1))
        return max(-(ADC_MAX + 1), min(ADC_MAX, code))

    def velocity(self, code: int, joint: int = 0) -> float:
        """The servo's velocity command for a D/A code on joint `joint` (0..3)."""
        d = self.dac
        volts = code / DAC_MAX * d.full_scale_volts * d.gain[joint] + d.offset_volts[joint]
        return volts / d.volts_per_rad_s

    def flat(self) -> np.ndarray:
        """The hardware's direction (counts, codes → SI) as its compiled code reads it
        (plant/hardware.py HwCal)."""
        e, s, d = self.encoders, self.strain, self.dac
        per_joint = tuple(d.volts_per_rad_s / g for g in d.gain)
        home = tuple(float(h) for h in e.home_counts)
        return flat(
            HwCal(
                home,
                e.counts_per_rad,
                s.adc_volts,
                s.zero_volts,
                s.volts_per_metre,
                d.limit_volts,
                per_joint,
                d.full_scale_volts,
            )
        )


class HwCal(NamedTuple):
    """A calibration's hardware direction, for compiled code."""

    home_counts: tuple[float, float, float, float]
    counts_per_rad: tuple[float, float, float, float]
    adc_volts: float
    zero_volts: float
    volts_per_metre: float
    limit_volts: float
    volts_per_rad_s: tuple[float, float, float, float]  # per joint, its D/A gain divided out
    full_scale_volts: float


def sensing_between(truth: Calibration, belief: Calibration) -> Sensing:
    """What a host believing `belief` reads and commands through a box that really is
    `truth` (plant/emulator.py's direction against plant/hardware.py's), in SI: the
    sim's mis-calibrated sensors and drives (SPEC §14)."""
    te, be, ts, bs, td, bd = (
        truth.encoders,
        belief.encoders,
        truth.strain,
        belief.strain,
        truth.dac,
        belief.dac,
    )
    slots = (0, 1, None, 2, 3)  # (u3: none on the box's arms)

    def per(f: Callable[[int], float], neutral: float) -> tuple[float, ...]:
        return tuple(neutral if i is None else f(i) for i in slots)

    return Sensing(
        per(lambda i: te.counts_per_rad[i] / be.counts_per_rad[i], 1.0),
        per(lambda i: (te.home_counts[i] - be.home_counts[i]) / be.counts_per_rad[i], 0.0),
        ts.volts_per_metre / bs.volts_per_metre,
        (ts.zero_volts - bs.zero_volts) / bs.volts_per_metre,
        ts.drift_volts_per_min / 60.0 / bs.volts_per_metre,
        per(
            lambda i: (
                bd.volts_per_rad_s
                / bd.gain[i]
                / bd.full_scale_volts
                * td.full_scale_volts
                * td.gain[i]
                / td.volts_per_rad_s
            ),
            1.0,
        ),
        per(lambda i: td.offset_volts[i] / td.volts_per_rad_s, 0.0),
    )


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
