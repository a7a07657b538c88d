"""The calibration file: conversions both ways, and every bad value named at start."""

from __future__ import annotations

import math

import numpy as np
import pytest

from server.errors import PlantError
from server.jit.codec import size, unflat_py
from server.plant.base import HOME, KernelReading
from server.plant.calibration import DEFAULT_CALIBRATION, HwCal, load_calibration
from server.plant.hardware_kernel import dac_code, take_status
from server.plant.sensors import ENC_STATE


def _hardware_side(cal, counts, adc: int) -> KernelReading:
    """The hardware backend's compiled codec on one status: angles, deflection."""
    held = np.zeros(size(KernelReading))
    take_status(cal.flat(), np.zeros(ENC_STATE), held, np.array(counts, dtype=float), adc, 0.0)
    return unflat_py(held, KernelReading)


def _dac(cal, dq: float) -> int:
    return int(dac_code(unflat_py(cal.flat(), HwCal), dq, 0))


def test_conversions_round_trip_within_one_count_or_code():
    """The box's side (the emulator, Python) and the hardware's (compiled) agree."""
    cal = load_calibration()
    q = (1.9, -0.4, 1.2, 0.3)
    r = _hardware_side(cal, cal.counts(q), cal.adc_code(0.0031))
    back = (r.q[0], r.q[1], r.q[3], r.q[4])
    assert max(abs(a - b) for a, b in zip(q, back, strict=True)) <= 0.5 / 31830.98 + 1e-12
    assert cal.counts((*HOME, *HOME)) == (0, 0, 0, 0)
    assert abs(r.defl - 0.0031) <= 0.5 * 0.02 / 4096
    assert cal.adc_code(1.0) == 2047 and cal.adc_code(-1.0) == -2048  # saturates
    assert abs(cal.velocity(_dac(cal, 1.25)) - 1.25) < 1e-4
    assert cal.velocity(_dac(cal, 99.0)) == pytest.approx(3.0, abs=1e-3)  # limit_volts


def _write(tmp_path, text):
    p = tmp_path / "cal.toml"
    p.write_text(text)
    return p


@pytest.mark.parametrize(
    ("edit", "pattern"),
    [
        (("counts_per_rad = [", "counts_per_rad = [-1.0, "), r"encoders\.counts_per_rad"),
        (("volts_per_metre = 1000.0", ""), r"strain\.volts_per_metre: Field required"),
        (("limit_volts = 9.0", "limit_volts = 12.0"), r"dac.*limit_volts must not exceed"),
        (("fault_after_ms = 20", "fault_after_ms = 80"), r"fault_after_ms must be shorter"),
        (("watchdog_ms = 50", 'watchdog_ms = "fast"'), r"link\.watchdog_ms"),
        (("[link]", "[link]\nspeed = 3"), r"link\.speed: Extra inputs"),
        (("zero_volts = 0.0", "zero_volts = nan"), r"strain\.zero_volts"),
        (("[dac]", "[dac\n"), r"not valid TOML"),
    ],
)
def test_a_bad_value_is_named(tmp_path, edit, pattern):
    text = DEFAULT_CALIBRATION.read_text()
    old, new = edit
    assert old in text
    with pytest.raises(PlantError, match=pattern):
        load_calibration(_write(tmp_path, text.replace(old, new, 1)))


def test_a_missing_file_is_named(tmp_path):
    with pytest.raises(PlantError, match=r"cannot read calibration file .*none\.toml"):
        load_calibration(tmp_path / "none.toml")


def test_the_shipped_file_matches_the_sim_sensors():
    cal = load_calibration()
    assert cal.encoders.counts_per_rad[0] == pytest.approx(200_000 / (2 * math.pi))
    # ±10 mm over the 12-bit converter, like the sim's strain-gauge model
    assert cal.strain.volts_per_metre * 0.01 == pytest.approx(cal.strain.adc_volts)
