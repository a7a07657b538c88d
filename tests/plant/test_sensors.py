"""Sensor models of SPEC §2.4."""

from __future__ import annotations

import math

import numpy as np
import pytest

from server.plant.sensors import Encoders, SensorParams, StrainGauge
from server.plant.sim import SimConfig, SimPlant, load_model


def test_encoder_quantum_is_2pi_over_200000():
    enc = Encoders(SensorParams())
    q = 2 * math.pi / 200_000
    assert enc.measure((0.4 * q, 0.6 * q, -0.6 * q, 1000.49 * q)) == pytest.approx(
        (0.0, q, -q, 1000 * q)
    )


def _gauge_series(x: float, n: int, seed: int = 0, **kw) -> np.ndarray:
    g = StrainGauge(SensorParams(**kw), 0.001, np.random.default_rng(seed))
    g.reset(x)
    return np.array([g.measure(x) for _ in range(n)])


def test_strain_gauge_noise_is_filtered_white_noise_of_sigma_10um():
    y = _gauge_series(0.0, 50_000, strain_adc_bits=24)  # fine ADC: see the noise itself
    # First-order discrete filter y += α (x + n − y): output variance σ² α / (2 − α).
    alpha = 1 - math.exp(-2 * math.pi * 100 * 0.001)
    expected = 1e-5 * math.sqrt(alpha / (2 - alpha))
    assert np.std(y) == pytest.approx(expected, rel=0.05)
    assert abs(np.mean(y)) < 3 * expected / math.sqrt(50_000 * (1 - alpha) / (1 + alpha)) + 1e-7


def test_strain_gauge_has_100hz_first_order_lag():
    g = StrainGauge(
        SensorParams(strain_noise_sigma=0.0, strain_adc_bits=24), 1e-4, np.random.default_rng(0)
    )
    g.reset(0.0)
    tau = 1 / (2 * math.pi * 100)
    ys = [g.measure(0.001) for _ in range(round(tau / 1e-4))]
    assert ys[-1] == pytest.approx(0.001 * (1 - math.exp(-1)), rel=0.01)  # 63 % after τ


def test_strain_gauge_is_12_bit_over_plus_minus_10mm_and_saturates():
    lsb = 0.02 / 4096
    y = _gauge_series(0.0012345, 10, strain_noise_sigma=0.0)
    assert np.allclose(y / lsb, np.round(y / lsb))
    assert y[-1] == pytest.approx(0.0012345, abs=lsb / 2)
    assert _gauge_series(0.05, 5, strain_noise_sigma=0.0)[-1] == pytest.approx(0.01 - lsb)
    assert _gauge_series(-0.05, 5, strain_noise_sigma=0.0)[-1] == pytest.approx(-0.01)


def test_same_seed_same_noise_other_seed_other_noise():
    a = _gauge_series(0.0, 100, seed=3)
    assert np.array_equal(a, _gauge_series(0.0, 100, seed=3))
    assert not np.array_equal(a, _gauge_series(0.0, 100, seed=4))


def test_sim_reports_measured_values_to_controllers_and_truth_to_the_log():
    plant = SimPlant(SimConfig(x_b0=0.003, q0=(1.0, 0.5, 2.0, -0.3)))
    plant.configure()
    plant.activate()
    r = plant.read()
    assert r.truth is not None
    assert r.truth.x_b == 0.003
    assert r.defl != r.truth.x_b and abs(r.defl - 0.003) < 6e-5  # noise + ADC
    quantum = 2 * math.pi / 200_000
    for qm, qt in zip(r.q, r.truth.q, strict=True):
        assert abs(qm - qt) <= quantum / 2 + 1e-15
        assert qm / quantum == pytest.approx(round(qm / quantum), abs=1e-6)


def test_sensor_parameters_come_from_the_model_file():
    assert SensorParams.from_model(load_model()) == SensorParams()


def test_joint_speeds_come_from_the_encoders_on_the_sim_as_on_the_hardware():
    """SPEC §2.4: the controllers see measured signals; both plants derive the joint
    speeds from encoder counts with the same function (plant/sensors.py)."""
    import numpy as np

    from server.control.limits import as_slots
    from server.plant.sensors import ENC_STATE, VELOCITY_ALPHA, encode, encoder_velocity
    from server.plant.sim import SimConfig, SimPlant

    quantum = 2 * np.pi / 200_000
    state = np.zeros(ENC_STATE)
    for k in range(200):  # 0.8 rad/s on joint u2, read at 1 kHz
        q = (0.0, encode(0.8 * k * 1e-3, quantum), 0.0, 0.0, 0.0)  # joint slots
        dq = encoder_velocity(state, q, 1e-3, VELOCITY_ALPHA)
    assert abs(dq[1] - 0.8) < quantum / 1e-3 and dq[0] == 0.0
    plant = SimPlant(SimConfig())
    plant.configure()
    plant.activate()
    readings = []
    for _ in range(400):
        readings.append(plant.read())
        plant.write((0.0, 1.0, 0.0, 0.0))
    r = readings[-1]
    assert r.dq != r.truth.dq  # measured, not the truth
    assert abs(r.dq[1] - r.truth.dq[1]) < 0.05  # within about a count a tick of it
    seen = np.array([x.dq[1] for x in readings[1:]])
    steps = np.diff([x.q[1] for x in readings])  # what the encoders saw, count by count
    est = np.zeros(ENC_STATE)
    replay = [encoder_velocity(est, as_slots(x.q), 1e-3, VELOCITY_ALPHA)[1] for x in readings][1:]
    np.testing.assert_array_equal(seen, replay)  # exactly the shared function's output
    assert np.abs(steps / quantum - np.round(steps / quantum)).max() < 1e-6
