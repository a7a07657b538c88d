"""The sim backend's lifecycle and its refusal of bad configuration."""

from __future__ import annotations

from pathlib import Path

import pytest
from pydantic import ValidationError

from server.errors import PlantError
from server.plant.sim import DEFAULT_MODEL, SimConfig, SimPlant, load_model


def test_lifecycle_runs_and_advances_one_control_period_per_write():
    plant = SimPlant(SimConfig(control_dt=0.002))
    plant.configure()
    plant.activate()
    for _ in range(10):
        plant.write((0.1, 0.0, 0.0, 0.0))
    assert plant.read().t == pytest.approx(0.02)
    plant.deactivate()
    assert list(plant.data.ctrl) == [0.0] * 4
    with pytest.raises(PlantError, match="before activate"):
        plant.write((0.0, 0.0, 0.0, 0.0))
    with pytest.raises(PlantError, match="not active"):  # nor from compiled code
        plant.prepare()


def test_control_step_must_be_a_whole_multiple_of_the_physics_step():
    with pytest.raises(PlantError, match="whole multiple"):
        SimPlant(SimConfig(control_dt=0.0015)).configure()


def test_velocity_servo_lags_the_command_with_about_25hz_bandwidth():
    plant = SimPlant(SimConfig(q0=(1.0, 1.0, 1.0, 1.0), sensor_noise=False))
    plant.configure()
    plant.activate()
    vel = []
    for _ in range(100):
        plant.write((0.0, 0.5, 0.0, 0.0))
        vel.append(plant.read().truth.dq[1])
    assert vel[0] < 0.5 * 0.5  # not a perfect velocity source
    # first-order response, τ = 1/(2π 25) = 6.4 ms: 63 % after ~6 ms
    k63 = next(i for i, v in enumerate(vel) if v >= 0.5 * 0.632)
    assert 3 <= k63 + 1 <= 10
    assert vel[-1] == pytest.approx(0.5, rel=0.02)


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("control_dt", 0.0, "control_dt"),
        ("control_dt", float("nan"), "control_dt"),
        ("x_b0", 1.0, "x_b0"),
        ("q0", (1.0, 2.0), "q0"),
        ("model_path", Path("/nonexistent/trep.xml"), "does not exist"),
        ("bogus", 1, "bogus"),
    ],
)
def test_bad_sim_configuration_names_the_field(field, value, match):
    with pytest.raises(ValidationError, match=match):
        SimConfig(**{field: value})


def test_bad_model_file_is_a_plant_error(tmp_path):
    bad = tmp_path / "bad.xml"
    bad.write_text("<mujoco><worldbody><body></mujoco>")
    with pytest.raises(PlantError, match="cannot load model file"):
        load_model(bad)


def test_model_missing_a_sensor_numeric_is_named(tmp_path):
    text = DEFAULT_MODEL.read_text().replace('<numeric name="strain_adc_bits" data="12"/>', "")
    path = tmp_path / "trep.xml"
    path.write_text(text)
    with pytest.raises(PlantError, match="strain_adc_bits"):
        SimPlant(SimConfig(model_path=path)).configure()


def test_model_with_wrong_joints_is_refused(tmp_path):
    text = DEFAULT_MODEL.read_text().replace('"q_l2"', '"elbow"')
    path = tmp_path / "trep.xml"
    path.write_text(text)
    with pytest.raises(PlantError, match="model joints must be"):
        SimPlant(SimConfig(model_path=path)).configure()


def test_a_non_finite_command_zeroes_every_servo_and_latches_a_fault_naming_the_joint():
    """SPEC §10: nothing non-finite reaches the physics, from any caller."""
    import math

    from server.plant.base import DIAG_FIELDS, FAULT_NONFINITE, fault_text

    d = {name: i for i, name in enumerate(DIAG_FIELDS)}
    for bad in (math.nan, math.inf, -math.inf):
        plant = SimPlant(SimConfig(sensor_noise=False))
        plant.configure()
        plant.activate()
        plant.write((0.5, 0.5, 0.5, 0.5))
        assert plant.data.ctrl.tolist() == [0.5] * 4
        plant.write((0.5, 0.5, bad, 0.5))  # the lower arm's first joint
        assert plant.data.ctrl.tolist() == [0.0] * 4
        diag = plant.diagnostics()
        assert diag[d["plant_fault"]] == FAULT_NONFINITE and diag[d["fault_joint"]] == 4
        assert fault_text(FAULT_NONFINITE, 4).endswith("joint q_l1")
        assert plant.read().q == pytest.approx(plant.read().q)  # still reads, finite
        plant.write((0.1, 0.0, 0.0, 0.0))  # latched: zero, the first fault's joint named
        assert plant.data.ctrl.tolist() == [0.0] * 4 and plant.diagnostics()[d["fault_joint"]] == 4
        plant.clear_faults()
        assert plant.diagnostics()[d["plant_fault"]] == 0
        plant.write((0.1, 0.0, 0.0, 0.0))
        assert plant.data.ctrl.tolist() == [0.1, 0.0, 0.0, 0.0]


@pytest.mark.parametrize("model", ["trep", "redundant"])
def test_set_state_puts_the_plant_where_asked_and_it_reads_and_steps_on_from_there(model):
    """The twin's re-sync (ground/twin.py) through the plant's own method: a state set
    reads back (truth, encoders, the gauge at rest there), a fault is cleared, and two
    plants set alike step alike; one never activated refuses."""
    from server.plant.sim import SHIPPED_MODELS

    cfg = SimConfig(model_path=SHIPPED_MODELS[model], sensor_noise=False)
    q, dq = (0.3, 1.2, 0.4, -0.5, -1.1), (0.01, -0.02, 0.03, 0.0, 0.02)
    with pytest.raises(PlantError, match="activate"):
        SimPlant(cfg).set_state(0.0, 0.0, q, dq)
    plants = []
    for _ in range(2):
        p = SimPlant(cfg)
        p.activate()
        p.write((float("nan"),) + (0.0,) * (p.model.nu - 1))  # a latched fault
        p.set_state(0.004, -0.01, q, dq)
        plants.append(p)
    r = plants[0].read()
    slots = q if plants[0].links_u == 3 else (q[0], q[1], q[3], q[4])
    assert r.truth.x_b == 0.004 and r.truth.dx_b == -0.01
    assert r.truth.q == pytest.approx(slots) and r.q == pytest.approx(slots, abs=1e-3)
    assert r.defl == pytest.approx(0.004, abs=1e-6)  # (the gauge at rest at x_b)
    assert plants[0].diagnostics()[0] == 0.0
    for p in plants:
        for _ in range(50):
            p.write((0.05,) * p.model.nu)
    a, b = plants[0].read(), plants[1].read()
    assert a.truth == b.truth and a.truth.q != pytest.approx(slots, abs=1e-3)


def test_a_truth_calibration_makes_the_sims_sensors_and_drives_err_as_that_box_would():
    """SPEC §14 on the sim: with the testbed-like box's calibration as the truth and the
    shipped one believed, the encoders, the gauge and the servos err as the emulated box
    read through the host's calibration does (plant/calibration.py both directions)."""
    import numpy as np

    from server.plant.base import HOME
    from server.plant.calibration import (
        DEFAULT_CALIBRATION,
        load_calibration,
        resolve_calibration,
        sensing_between,
    )
    from server.plant.protocol import ADC_MAX, DAC_MAX

    true_cal = resolve_calibration("testbed-like")
    truth, belief = load_calibration(true_cal), load_calibration(DEFAULT_CALIBRATION)
    q = (HOME[0] + 0.3, -0.2, HOME[0] - 0.1, 0.4)
    plant = SimPlant(SimConfig(sensor_noise=False, truth_calibration=true_cal, q0=q, x_b0=0.002))
    plant.activate()
    exact = SimPlant(SimConfig(sensor_noise=False, q0=q, x_b0=0.002))
    exact.activate()
    r, r0 = plant.read(), exact.read()
    # the box's counts read back through the host's calibration
    counts = truth.counts(q)
    host_q = [h0 + (c - hb) / k for c, h0, hb, k in
              zip(counts, (*HOME, *HOME), belief.encoders.home_counts,
                  belief.encoders.counts_per_rad, strict=True)]  # fmt: skip
    assert r.q == pytest.approx(host_q, abs=2 * plant.sensors.encoder_quantum)
    assert np.abs(np.subtract(r.q, r0.q)).max() > 1e-4  # (a few counts off: it errs)
    s = belief.strain
    volts = truth.adc_code(0.002) / (ADC_MAX + 1) * s.adc_volts
    host_defl = (volts - s.zero_volts) / s.volts_per_metre
    assert r.defl == pytest.approx(host_defl, abs=2 * plant.sensors.adc_lsb)
    assert r.defl > r0.defl + 5e-5  # (3 % more, 20 µm of zero)
    # the servos: what the host asks is what the box's D/A does with the host's code
    d = belief.dac
    ask = (0.1, -0.2, 0.15, 0.05)
    code = [round(v * d.volts_per_rad_s / g / d.full_scale_volts * DAC_MAX)
            for v, g in zip(ask, d.gain, strict=True)]  # fmt: skip
    plant.write(ask)
    box = [truth.velocity(c, j) for j, c in enumerate(code)]
    lsb = d.full_scale_volts / DAC_MAX / d.volts_per_rad_s  # (the host's code: quantized)
    assert plant.data.ctrl.tolist() == pytest.approx(box, abs=2 * lsb)
    assert plant.data.ctrl[0] == pytest.approx(1.03 * ask[0])  # (its gain, 3 % high)
    # the gauge's zero drifts with the box's time (3 mV a minute: 48.5 nm a second)
    for _ in range(999):
        plant.write((0.0,) * 4)
    sense = sensing_between(truth, belief)
    assert sense.gauge_drift == pytest.approx(0.003 / 60 / belief.strain.volts_per_metre)
    assert plant.clock[0] == pytest.approx(1.0)
    # a host believing the box's own calibration sees it exact, but for the zero's
    # drift (the host's calibration has none: a static one cannot remove it)
    own, none = sensing_between(truth, truth), sensing_between(belief, belief)
    flat = lambda v: np.hstack([np.atleast_1d(f) for f in v])  # noqa: E731
    assert flat(own._replace(gauge_drift=0.0)) == pytest.approx(flat(none))
    assert own.gauge_drift > 0
