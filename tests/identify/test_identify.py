"""Identification on mujoco.sysid (SPEC §14): known perturbations of a sim truth are
recovered with intervals that hold them; what the data cannot determine is said so."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import mujoco
import numpy as np
import pytest

from server.cli import main
from server.identify.data import load
from server.identify.excitation import PRESET, SETTINGS, excitation
from server.identify.fit import identify
from server.identify.params import DEFAULT_FIT, IdentifyError, parse_fit
from server.inputfile import InputTrack
from server.plant.calibration import load_calibration, resolve_calibration
from server.plant.sim import DEFAULT_MODEL
from server.recording.as_csv import write_state_csv
from server.tools.replay import make_config, run_replay

TRUTH = {"base.stiffness": 320.0, "base.damping": 2.5, "payload.u": 0.115}
# SPEC §14's targets: K_b and the gauge gain within 2 %, D_b and the payloads 10 %
TARGET = {"base.stiffness": 0.02, "gauge.gain": 0.02, "base.damping": 0.10, "payload.u": 0.10}
SECONDS = 30.0  # the upper arm's part of a 60 s run, and its ring-down
BOX = resolve_calibration("testbed-like")


def _truth(tmp: Path) -> Path:
    spec = mujoco.MjSpec.from_file(str(DEFAULT_MODEL))
    spec.joint("x_b").stiffness[0] = TRUTH["base.stiffness"]
    spec.joint("x_b").damping[0] = TRUTH["base.damping"]
    spec.body("u_tip_payload").mass = TRUTH["payload.u"]
    path = tmp / "truth.xml"
    path.write_text(spec.to_xml())
    return path


def _record(tmp: Path, truth: Path, settings: tuple[str, ...], name: str,
            track: InputTrack | None = None) -> Path:  # fmt: skip
    """`track`: the excitation's first SECONDS of a 60 s run (the upper arm's part)."""
    if track is None:
        full = excitation(60.0)
        keep = full.t < SECONDS
        track = replace(full, t=full.t[keep], axes=full.axes[keep], buttons=full.buttons[keep])
    cfg = make_config(PRESET, [*settings, f"sim.plant_model={truth}"])
    rows = run_replay(track, cfg)
    out = tmp / name
    write_state_csv(out, rows)
    return out


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, Path]:
    tmp = tmp_path_factory.mktemp("identify")
    truth = _truth(tmp)
    return {
        "truth": truth,
        "both": _record(tmp, truth, SETTINGS, "both.csv"),
        "upper": _record(tmp, truth, ("limits.dq_max=1.5",), "upper.csv"),
        # the same robot through the testbed-like I/O box, the shipped calibration believed:
        # a whole 30 s calibration run (both arms: each D/A's gain needs its joint moved)
        "box": _record(
            tmp, truth, (*SETTINGS, f"sim.truth_calibration={BOX}"), "box.csv", excitation(SECONDS)
        ),
    }


def test_the_boxs_errors_on_the_sim_are_recovered_within_their_intervals(runs):
    """SPEC §14's sensing side on the sim plant (SimConfig.truth_calibration): the
    gauge's gain and zero and each D/A's gain, with the robot's own, from one run."""
    box = load_calibration(BOX)
    truth = {**TRUTH, "gauge.gain": box.strain.volts_per_metre, "gauge.zero": box.strain.zero_volts,
             **{f"dac.gain.{j}": g for j, g in zip(("u1", "u2", "l1", "l2"), box.dac.gain,
                                                   strict=True)}}  # fmt: skip
    fit = identify([load(runs["box"])], DEFAULT_MODEL, load_calibration(), tuple(truth))
    for n, v in truth.items():
        p = fit.params[n]
        assert p["identifiable"] and p["lo"] <= v <= p["hi"], (n, p, v)
        assert p["value"] != pytest.approx(p["nominal"], rel=1e-3), (n, p)  # (it erred)
    assert abs(fit.params["gauge.gain"]["value"] / box.strain.volts_per_metre - 1) < 0.02
    for j in ("u1", "u2", "l1", "l2"):
        assert fit.params[f"dac.gain.{j}"]["value"] == pytest.approx(truth[f"dac.gain.{j}"],
                                                                     rel=0.005)  # fmt: skip


def test_known_perturbations_are_recovered_within_their_intervals(runs):
    names = ("base.stiffness", "base.damping", "payload.u", "gauge.gain")
    fit = identify([load(runs["both"])], DEFAULT_MODEL, load_calibration(), names)
    truth = {**TRUTH, "gauge.gain": 1000.0}
    for n in names:
        p = fit.params[n]
        assert p["identifiable"], (n, p)
        assert p["lo"] <= truth[n] <= p["hi"], (n, p, truth[n])
        assert abs(p["value"] - truth[n]) / truth[n] < TARGET[n], (n, p)
        assert p["nominal"] != pytest.approx(truth[n]) or n == "gauge.gain"
    for s, before in fit.residual_before.items():
        assert fit.residual_after[s] <= before, s
    # the gauge's residual falls to its noise (~6 µm), from the nominal model's misfit
    assert fit.residual_after["defl_meas"] < 1e-5 < fit.residual_before["defl_meas"]
    assert "weighed base mass" in fit.scale


def test_a_parameter_the_data_cannot_determine_is_said_so_and_kept_nominal(runs):
    # The lower arm holds still in preset sc: nothing shows its joint's friction.
    fit = identify(
        [load(runs["upper"])], DEFAULT_MODEL, load_calibration(), ("base.stiffness", "friction.l1")
    )
    f = fit.params["friction.l1"]
    assert f["identifiable"] is False and f["value"] == f["nominal"] == 0.0
    assert "joint l1" in f["needs"]
    k = fit.params["base.stiffness"]
    assert k["identifiable"] and abs(k["value"] - TRUTH["base.stiffness"]) / 320 < 0.02


def test_the_cli_prints_the_json_and_writes_the_files(runs, tmp_path, capsys):
    out = tmp_path / "fit"
    assert (
        main(
            [
                "identify",
                str(runs["both"]),
                "--out",
                str(out),
                "--fit",
                "base.stiffness,payload.u",
                "-q",
            ]
        )
        == 0
    )
    doc = json.loads(capsys.readouterr().out)
    assert set(doc["base.stiffness"]) >= {"value", "lo", "hi", "nominal", "identifiable"}
    assert set(doc["residual_before"]) == {"defl_meas", "q_u1", "q_u2", "q_l1", "q_l2"}
    model = mujoco.MjModel.from_xml_path(str(out / "model.xml"))
    assert model.jnt_stiffness[0] == pytest.approx(doc["base.stiffness"]["value"], rel=1e-5)
    assert model.body("u_tip_payload").mass[0] == pytest.approx(doc["payload.u"]["value"], rel=1e-5)
    cal = load_calibration(out / "calibration.toml")
    assert cal.strain.volts_per_metre == 1000.0  # not fitted: as it was
    page = (out / "report.html").read_text()
    assert "base.stiffness" in page and 'src="https://' not in page and "googleapis" not in page
    assert "Plotly" in page  # the plotting library inlined: it works offline


@pytest.mark.parametrize(
    ("args", "says"),
    [
        (["--fit", "base.stifness"], "unknown parameter base.stifness"),
        (["--model", "nothing.xml"], "neither a shipped model"),
    ],
)
def test_bad_options_are_named_and_write_nothing(runs, tmp_path, capsys, args, says):
    out = tmp_path / "out"
    assert main(["identify", str(runs["both"]), "--out", str(out), "-q", *args]) == 2
    assert says in capsys.readouterr().err
    assert not out.exists()


def test_bad_recordings_are_named_and_write_nothing(runs, tmp_path, capsys):
    import polars as pl

    frame = pl.read_csv(runs["both"])
    short = tmp_path / "short.csv"
    frame.head(3000).write_csv(short)
    still = tmp_path / "still.csv"
    frame.with_columns(
        [pl.lit(0.0).alias(f"dq_cmd_{j}") for j in ("u1", "u2", "l1", "l2")]
    ).write_csv(still)
    nan = tmp_path / "nan.csv"
    frame.with_columns(
        pl.when(pl.col("t") > 5).then(float("nan")).otherwise(pl.col("q_u1")).alias("q_u1")
    ).write_csv(nan)
    foreign = tmp_path / "foreign.csv"
    foreign.write_text("a,b\n1,2\n")
    for path, says in [
        (short, "too short"),
        (still, "no servo commands"),
        (nan, "column q_u1 holds a non-finite value"),
        (foreign, "no column"),
        (tmp_path / "none.csv", "no such recording"),
    ]:
        out = tmp_path / f"out-{path.stem}"
        assert main(["identify", str(path), "--out", str(out), "-q"]) == 2, path
        assert says in capsys.readouterr().err, path
        assert not out.exists()


TREP_XML = (Path(__file__).parents[2] / "server" / "plant" / "trep.xml").read_text()


@pytest.mark.parametrize(
    ("xml", "says"),
    [
        (
            "<mujoco><worldbody><body><joint name='x_b' type='slide'/></body></worldbody></mujoco>",
            "has no joint u1",
        ),
        ("<mujoco><worldbody>", "does not compile"),  # not even XML
        (
            TREP_XML.replace("<worldbody>", "<worldbody><geom type='mesh' mesh='none'/>", 1),
            "does not compile",
        ),
    ],
)
def test_a_model_that_does_not_compile_is_named(runs, tmp_path, xml, says):
    bad = tmp_path / "bad.xml"
    bad.write_text(xml)
    with pytest.raises(IdentifyError, match=says):
        identify([load(runs["both"])], bad, load_calibration(), parse_fit("base.stiffness"))


def test_a_command_is_held_against_the_step_it_drove_through_an_io_box(runs, tmp_path, capsys):
    """The I/O box applies a command at its next tick, after the status it answered: a
    recording made through it says so (Meta.command_lag_ticks, from the plant), and
    identification drives each step with the command of `lag` rows before."""
    from server.identify.data import Measured
    from server.plant.factory import command_lag

    assert (command_lag("sim"), command_lag("hardware")) == (0, 1)
    rec = load(runs["both"])
    assert rec.lag == 0 and rec.applied is rec.cmd
    late = replace(rec, lag=2)
    assert np.array_equal(late.applied[2:], rec.cmd[:-2])
    assert np.array_equal(late.applied[:2], rec.cmd[:1].repeat(2, axis=0))
    assert isinstance(late, Measured) and late.applied.shape == rec.cmd.shape
    out = tmp_path / "out"
    assert main(["identify", str(runs["both"]), "--out", str(out), "--command-lag", "11"]) == 2
    assert "--command-lag 11: 0 to 10 ticks" in capsys.readouterr().err
    assert not out.exists()


def test_the_redundant_arm_is_identified_with_its_third_joint(tmp_path, capsys):
    """SPEC §2.6's 3-link upper arm (JOINT u3 in SPEC §14's names): its calibration
    excitation (preset redundant-free: teleoperated, nothing reactionless) on a truth with
    a stiffer beam, a heavier tip and friction in u3; `trep identify` on its CSV picks the
    redundant model itself and holds u3's encoder too."""
    from server.identify.excitation import PRESETS
    from server.plant.sim import resolve_model
    from server.recording.as_csv import write_state_csv

    model = resolve_model("redundant")
    spec = mujoco.MjSpec.from_file(str(model))
    truth_values = {**TRUTH, "friction.u3": 0.01}
    spec.joint("x_b").stiffness[0] = TRUTH["base.stiffness"]
    spec.joint("x_b").damping[0] = TRUTH["base.damping"]
    spec.body("u_tip_payload").mass = TRUTH["payload.u"]
    spec.joint("q_u3").frictionloss = truth_values["friction.u3"]
    truth = tmp_path / "truth.xml"
    truth.write_text(spec.to_xml())
    sets = [*SETTINGS, f"sim.model_path={model}", f"sim.plant_model={truth}"]
    rows = run_replay(excitation(SECONDS), make_config(PRESETS[3], sets))
    run = tmp_path / "redundant.csv"
    write_state_csv(run, rows, 3)
    names = (*truth_values, "servo.kv.u3")
    out = tmp_path / "fit"
    assert main(["identify", str(run), "--out", str(out), "--fit", ",".join(names), "-q"]) == 0
    doc = json.loads(capsys.readouterr().out)
    for n, v in truth_values.items():
        p = doc[n]
        assert p["identifiable"] and p["lo"] <= v <= p["hi"], (n, p, v)
    k_b = doc["base.stiffness"]["value"]
    assert abs(k_b / TRUTH["base.stiffness"] - 1) < TARGET["base.stiffness"], k_b
    assert "q_u3" in doc["residual_after"]
    assert doc["residual_after"]["q_u3"] < doc["residual_before"]["q_u3"]
    fitted = mujoco.MjModel.from_xml_path(str(out / "model.xml"))
    assert fitted.nq == 6
    # (model.xml holds 6 significant digits, as MuJoCo writes it)
    assert fitted.joint("q_u3").frictionloss[0] == pytest.approx(
        doc["friction.u3"]["value"], rel=1e-5
    )
    # a 2-link recording cannot be asked for u3, nor fitted on the 3-link model
    assert main(["identify", str(run), "--out", str(tmp_path / "x"), "--fit", "servo.kv.u3",
                 "--model", "trep", "-q"]) == 2  # fmt: skip
    assert "has no joint u3" in capsys.readouterr().err


def test_a_2_link_recording_asked_for_u3_is_refused(runs, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["identify", str(runs["upper"]), "--out", str(out), "--fit", "friction.u3"]) == 2
    assert "--fit friction.u3: the arm recorded has joints u1 u2 l1 l2" in capsys.readouterr().err
    assert not out.exists()
    # nor fitted on the 3-link model
    assert main(["identify", str(runs["upper"]), "--out", str(out), "--model", "redundant"]) == 2
    assert "the model trep-redundant.xml has a joint u3 it lacks" in capsys.readouterr().err
    assert not out.exists()


def test_a_fit_at_its_noise_floor_stops_trying_steps_that_lower_nothing(runs, monkeypatch):
    """mujoco.minimize raises its regulariser 1.26-fold a rejected try, up to 1e8: at a
    fit's noise floor that was ~150 full rollouts for nothing. The fit ends after
    MAX_TRIALS in a row, where the optimiser stands."""
    import server.identify.fit as fit_module

    made = fit_module.Problem.residual_fn
    streaks = [0]

    def residual_fn(self):
        fn = made(self)

        def counted(x, params, **kw):
            if np.ndim(x) == 2 and np.shape(x)[1] > 1:
                streaks.append(0)  # a Jacobian: the next step's tries begin
            elif np.ndim(x) == 2:  # a try (the optimiser's points are columns)
                streaks[-1] += 1
            return fn(x, params, **kw)

        return counted

    monkeypatch.setattr(fit_module.Problem, "residual_fn", residual_fn)
    fit = identify([load(runs["box"])], DEFAULT_MODEL, load_calibration(), DEFAULT_FIT)
    assert max(streaks) <= fit_module.MAX_TRIALS + 1, streaks
    assert fit.residual_after["defl_meas"] < fit.residual_before["defl_meas"]
