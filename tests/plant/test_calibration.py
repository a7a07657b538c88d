"""The calibration file: conversions both ways, and every bad value named at start."""

from __future__ import annotations

import math

import pytest

from server.errors import PlantError
from server.plant.base import HOME
from server.plant.calibration import DEFAULT_CALIBRATION, load_calibration


def test_conversions_round_trip_within_one_count_or_code():
    cal = load_calibration()
    q = (1.9, -0.4, 1.2, 0.3)
    back = cal.angles(cal.counts(q))
    assert max(abs(a - b) for a, b in zip(q, back, strict=True)) <= 0.5 / 31830.98 + 1e-12
    assert cal.counts((*HOME, *HOME)) == (0, 0, 0, 0)
    assert abs(cal.deflection(cal.adc_code(0.0031)) - 0.0031) <= 0.5 * 0.02 / 4096
    assert cal.adc_code(1.0) == 2047 and cal.adc_code(-1.0) == -2048  # saturates
    assert abs(cal.velocity(cal.dac_code(1.25)) - 1.25) < 1e-4
    assert cal.velocity(cal.dac_code(99.0)) == pytest.approx(3.0, abs=1e-3)  # limit_volts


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
