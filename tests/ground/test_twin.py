"""The ground's twin (SPEC §12): set to a confirmed state, it runs the robot's ticks
again to the last bit, and takes a mode set on its way up at the tick it lands."""

from __future__ import annotations

import numpy as np
import pytest

from server.control.config import ControlConfig
from server.control.controller import Controller
from server.control.modelcheck import analytic_model
from server.control.modes import preset
from server.control.tick import N_COLUMNS, run_ticks
from server.ground.twin import Twin, shown
from server.plant.sim import SHIPPED_MODELS, SimConfig, SimPlant
from server.signals import ROW_COLUMNS
from server.tools.phantom_errors import before_tick, operator_track

C = {n: i for i, n in enumerate(ROW_COLUMNS)}


def _robot(cfg: ControlConfig, seed: int, sensor_noise: bool = True):
    """The robot the twin is held against: the sim plant and its controllers, with a
    seeded operator's 3 s track and room for its 3000 rows."""
    plant = SimPlant(SimConfig(seed=seed, sensor_noise=sensor_noise))
    plant.activate()
    ctrl = Controller(cfg, plant.control_dt, analytic_model(plant.model))
    return plant, ctrl, operator_track(cfg, 3.0, seed=seed), np.zeros((3000, N_COLUMNS))


def test_the_twin_synced_to_a_row_runs_that_tick_again_to_the_last_bit():
    """The row of tick k and the controllers' and sensor filters' state before it are
    all the twin needs: the ticks after k come out bit-exact, but for what the gauge's
    noise (which the twin cannot know) reaches."""
    cfg = ControlConfig(**preset("sc"))
    plant, ctrl, (times, cmds, halts), rows = _robot(cfg, 3)
    run_ticks(plant, ctrl, times, cmds, halts, rows[:1500], 0)
    pre = before_tick(ctrl, plant)
    run_ticks(plant, ctrl, times, cmds, halts, rows[1500:], 1500)
    assert np.ptp(rows[:, C["ee_u_x"]]) > 0.02  # the arm went somewhere
    twin = Twin(SHIPPED_MODELS["trep"], plant.control_dt, cfg.model_dump(mode="json"))
    twin.sync(rows[1500], pre)
    got = twin.run(times, cmds, halts, 1500)
    # (the gauge's noise, and the base observer it feeds: the twin's gauge is noiseless)
    noisy = ("defl_meas", "xb_est", "dxb_est")
    keep = [i for i, n in enumerate(ROW_COLUMNS) if n not in noisy]
    assert np.array_equal(got[:, keep], rows[1500:, keep])
    # the shown path: every 5th tick and the last, the phantom's columns
    path = shown(got)
    assert path[0, 0] == pytest.approx(rows[1504, C["t"]]) and path[-1, 0] == rows[-1, C["t"]]


def test_a_mode_set_on_its_way_up_is_taken_at_the_tick_it_lands_to_the_last_bit():
    """Modes changed on the ground reach the robot a link's delay later, and the loop
    takes them before the tick they land at: the twin synced to a state before they
    land runs on under the old modes and takes the new ones at that tick, bit-exact;
    the robot's state carries the version in force, so a later re-sync starts under
    the new ones."""
    old, new = ControlConfig(**preset("sc")), ControlConfig(**preset("dls"))
    plant, ctrl, (times, cmds, halts), rows = _robot(old, 4, sensor_noise=False)
    run_ticks(plant, ctrl, times, cmds, halts, rows[:1000], 0)
    pre = before_tick(ctrl, plant)
    run_ticks(plant, ctrl, times, cmds, halts, rows[1000:1700], 1000)
    ctrl.reconfigure(new)  # (control/loop.py `modes`, before tick 1700)
    run_ticks(plant, ctrl, times, cmds, halts, rows[1700:2000], 1700)
    pre_2000 = before_tick(ctrl, plant)
    run_ticks(plant, ctrl, times, cmds, halts, rows[2000:], 2000)
    doc_old, doc_new = old.model_dump(mode="json"), new.model_dump(mode="json")
    twin = Twin(SHIPPED_MODELS["trep"], plant.control_dt, doc_old)
    landing = [(1700, 2, doc_new)]
    twin.sync(rows[1000], pre, 1, doc_old)
    got = np.concatenate([twin.run(times, cmds, halts, 400, landing),
                          twin.run(times, cmds, halts, 1600, landing)])  # fmt: skip
    assert np.array_equal(got, rows[1000:]) and twin.version == 2
    # a re-sync after it landed: under the new modes (the twin was made with the old)
    twin.sync(rows[2000], pre_2000, 2, doc_new)
    assert np.array_equal(twin.run(times, cmds, halts, 1000, landing), rows[2000:])
    # what the ground did before: the new modes from the confirmed state on
    wrong = Twin(SHIPPED_MODELS["trep"], plant.control_dt, doc_new)
    wrong.sync(rows[1000], pre)
    early = wrong.run(times, cmds, halts, 700)
    tip = np.hypot(*(early[:, C[c]] - rows[1000:1700, C[c]] for c in ("ee_u_x", "ee_u_y")))
    assert tip.max() > 1e-4, tip.max()  # (wrong by this much before they landed)


def test_a_plans_preview_carries_its_band_and_marks_where_it_is_wide():
    """SPEC §12: the preview's path carries the ensemble's band, and each stretch wider
    than the threshold is an "uncertain" event with its end and its widest; under `sc`
    (the noise reaches no arm) the real members agree with the twin."""
    from server.ground.ensemble import Ensemble
    from server.ground.twin import preview

    cfg = ControlConfig(**preset("vs-upper"))
    plant, ctrl, (times, cmds, halts), rows = _robot(cfg, 3)
    run_ticks(plant, ctrl, times, cmds, halts, rows[:1000], 0)
    pre = before_tick(ctrl, plant)
    run_ticks(plant, ctrl, times, cmds, halts, rows[1000:1001], 1000)
    doc = cfg.model_dump(mode="json")
    twin = Twin(SHIPPED_MODELS["trep"], plant.control_dt, doc)

    def fake(pick, phantom):  # 3 mm from 0.5 s to 1.0 s into the plan, 0 elsewhere
        t = phantom[:, 0] - phantom[0, 0]
        return np.column_stack([np.where((t >= 0.5) & (t < 1.0), 3e-3, 0.0), np.zeros(len(t))])

    got = preview(twin, rows[1000], pre, times, cmds, halts, 1500, 10, fake, 2e-3)
    wide = [e for e in got["events"] if e["kind"] == "uncertain"]
    assert len(wide) == 1 and wide[0]["band_mm"] == 3.0, wide
    assert wide[0]["t"] == pytest.approx(0.5) and wide[0]["until"] == pytest.approx(0.99), wide
    assert got["path"].shape[1] == 8 and np.nanmax(got["path"][:, 7]) == 3e-3
    # the real ensemble: under vs-lower the noise moves the arm (a band), under sc not
    for name, some in (("vs-lower", True), ("sc", False)):
        d = ControlConfig(**preset(name)).model_dump(mode="json")
        ens = Ensemble(SHIPPED_MODELS["trep"], plant.control_dt, d, 4)
        band_of = ens.preview_band(rows[1000], pre, d, (times, cmds, halts), 1500)
        t2 = Twin(SHIPPED_MODELS["trep"], plant.control_dt, d)
        got = preview(t2, rows[1000], pre, times, cmds, halts, 1500, 10, band_of, 2e-3)
        width = np.nanmax(got["path"][:, 7])
        assert (width > 1e-6) == some and width < 2e-3, (name, width)
        assert not ens.synced[0]  # (out of the live band until re-synced)


def test_a_fits_intervals_spread_the_members_model_and_sensing_and_widen_the_band(tmp_path):
    """SPEC §12 on a fitted model (§14): each member plays a robot drawn within the
    fit's intervals, its model (K_b, the payload) and its sensing (the gauge's gain and
    zero, each D/A's gain, as plant/sensors.py Sensing), so under `sc`, where the noise
    reaches no arm and the shipped model's band is 0, the band has a width."""
    import json
    import shutil

    from server.ground.ensemble import Ensemble

    model = tmp_path / "model.xml"
    shutil.copy(SHIPPED_MODELS["trep"], model)
    fit = {"base.stiffness": (293.0, 285.0, 301.0), "payload.u": (0.095, 0.085, 0.105),
           "gauge.gain": (1000.0, 980.0, 1020.0), "gauge.zero": (0.0, -0.002, 0.002),
           "dac.gain.u1": (1.0, 0.99, 1.01), "servo.kv.u2": (0.641, 0.6, 0.7),
           "base.damping": (2.12, 1.0, 3.0)}  # fmt: skip
    doc = {k: {"value": v, "lo": lo, "hi": hi, "identifiable": True}
           for k, (v, lo, hi) in fit.items()}  # fmt: skip
    doc["base.damping"]["identifiable"] = False  # (not determined: not spread)
    (tmp_path / "result.json").write_text(json.dumps(doc))
    d = ControlConfig(**preset("sc")).model_dump(mode="json")
    ens = Ensemble(model, 0.001, d, 4)
    k_b = [m.plant.model.jnt_stiffness[0] for m in ens.members]
    gains = [m.plant._sense.gauge_gain for m in ens.members]
    dac = [m.plant._sense.dac_gain[0] for m in ens.members]
    zero = [m.plant._sense.gauge_zero for m in ens.members]
    assert all(285.0 <= k <= 301.0 for k in k_b) and len(set(k_b)) == 4
    assert all(0.98 <= g <= 1.02 for g in gains) and len(set(gains)) == 4
    assert all(0.99 <= g <= 1.01 for g in dac) and len(set(dac)) == 4
    assert all(-2e-6 <= z <= 2e-6 for z in zero) and len(set(zero)) == 4  # (V → m)
    assert {m.plant.model.dof_damping[0] for m in ens.members} == {2.12}
    cfg = ControlConfig(**preset("sc"))
    plant, ctrl, (times, cmds, halts), rows = _robot(cfg, 3)
    run_ticks(plant, ctrl, times, cmds, halts, rows[:1000], 0)
    pre = before_tick(ctrl, plant)
    run_ticks(plant, ctrl, times, cmds, halts, rows[1000:1001], 1000)
    from server.ground.twin import preview

    band_of = ens.preview_band(rows[1000], pre, d, (times, cmds, halts), 1500)
    got = preview(Twin(model, 0.001, d), rows[1000], pre, times, cmds, halts, 1500, 10,
                  band_of, 2e-3)  # fmt: skip
    assert np.nanmax(got["path"][:, 7]) > 1e-6  # (0 on the shipped model: the test above)
    # a model no fit wrote: exact
    plain = Ensemble(SHIPPED_MODELS["trep"], 0.001, d, 2)
    assert plain.sensing == {} and plain.members[0].plant._sense.gauge_gain == 1.0
