"""`trep bench --json` runs end to end and prints one JSON object with the SPEC §9 keys
(the figures themselves are measured by the command, not asserted here)."""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from server.control.modes import PRESETS_2, PRESETS_3
from server.tools.bench import TARGETS

KEYS = (
    "loop_hz",
    "period_jitter_p99_us",
    "overrun_ratio",
    "tick_p99_us",
    "replay_rtf",
    "compare_speedup",
    "input_to_command_p99_ms",
    "startup_s",
    "telemetry_hz",
    "replay_rtf_min",
    "sweep_speedup",
    "predict_tip_err_p95_mm",
    "predict_tip_err_p95_noisy_mm",
    "predict_band_coverage",
    "predict_band_sc_p95_mm",
    "delay_task_ratio",
    "identify_err_pct_max",
    "mismatch_phantom_p95_mm",
    "render_rtf",
)


@pytest.mark.wallclock("runs the timed benchmarks on a shared VM")
def test_bench_json_has_every_spec_key_and_the_side_by_side_controllers(tmp_path):
    trep = shutil.which("trep") or str(Path(sys.executable).with_name("trep"))
    proc = subprocess.run(
        [
            trep,
            "bench",
            "--json",
            "--seconds",
            "3",
            "--replay-minutes",
            "0.1",
            "--replay-runs",
            "1",
            "--compare-minutes",
            "0.05",
            "--phantom-seconds",
            "8",
            "--calibration-seconds",
            "20",
        ],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "bench: live" in proc.stderr  # progress shown while it runs
    result = json.loads(proc.stdout)  # one JSON object, nothing else on stdout
    assert set(KEYS) == set(TARGETS)
    for key in KEYS:
        assert isinstance(result[key], float) and math.isfinite(result[key]), key
        assert "met" in result["targets"][key]
    assert result["machine"]["cpus"] >= 1 and result["machine"]["mujoco"]
    assert set(result["controllers"]) == {"sc", "dls", "jinv"}
    sc, jinv = result["controllers"]["sc"], result["controllers"]["jinv"]
    assert sc["direction_error_p99_deg"] < jinv["direction_error_p99_deg"]
    assert 0.0 < result["loop_hz"] < 1100.0 and result["telemetry_hz"] > 0.0
    assert result["recording_error"] is None
    # percentiles over every tick of the live window, from the loop's histograms
    assert result["timed_ticks"] >= 2500
    assert result["tick_median_us"] <= result["tick_p99_us"] <= result["tick_max_us"]
    assert result["period_jitter_p99_us"] <= result["period_jitter_max_us"]
    pieces = result["tick_pieces_us"]
    assert set(pieces) == {"mujoco_step", "sensors", "controllers_and_limits", "whole_tick"}
    assert all(v > 0 for v in pieces.values())
    assert result["mujoco_rtf"] > 0 and 0 < result["replay_vs_mujoco"] < 1.5
    # a process on 1 s of input: what a replay costs whatever its length (start-up, exit)
    assert 0 < result["replay_fixed_s"] < 30 and "replay_marginal_rtf" in result
    assert result["compare_speedup"] > 0 and result["startup_s"] > 0
    assert result["replay_rtf_min"] <= result["replay_rtf_presets"]["sc"]  # the slowest
    assert set(result["replay_rtf_presets"]) == set(PRESETS_2)
    # the phantom: every preset of both models, and what it costs live at 8 s
    assert {(r["model"], r["preset"]) for r in result["phantom_table"]} == {
        *(("trep", p) for p in PRESETS_2),
        *(("redundant", p) for p in PRESETS_3),
    }
    # (SPEC §12: 0.5 mm for the laws that feed no sensor noise into motion, 1.0 for those
    # that do; the band's coverage the worst preset's)
    table = result["phantom_table"]
    assert result["predict_tip_err_p95_mm"] == max(
        r["tip_err_p95_mm"] for r in table if not r["feeds_noise"]
    )
    assert result["predict_tip_err_p95_noisy_mm"] == max(
        r["tip_err_p95_mm"] for r in table if r["feeds_noise"]
    )
    assert result["predict_band_coverage"] == min(r["band_coverage"] for r in table)
    assert {"redundant-vs", "redundant-dual"} <= {r["preset"] for r in table if r["feeds_noise"]}
    # (the rate itself is the bench's figure: under the suite's load only a collapse)
    assert result["phantom_error"] is None and result["phantom_resync_hz"] > 1.0
    assert 0.0 < result["phantom_cpu_share_8s"] < 1.0 and result["phantom_live_checked"] > 0
    # the band's ensemble, and the phantom without it beside it
    assert 0.0 < result["phantom_ensemble_cpu_share_8s"] < result["phantom_cpu_share_8s"]
    assert 0.0 < result["phantom_cpu_share_8s_no_band"] < 1.0
    assert result["sweep_speedup"] > 0 and set(result["sweep_cells_per_s"]) == {"1", "2"}
    # identification on the testbed-like truth (a short run here: the figures are the
    # benchmark's own) and the phantom on it, fitted against nominal
    assert set(result["identify_err_pct"]) >= {"base.stiffness", "gauge.gain"}
    err = result["identify_err_pct"]
    assert result["identify_err_pct_max"] == max(err["base.stiffness"], err["gauge.gain"])
    assert result["mismatch_phantom_nominal_p95_mm"] > 0 and result["identify_fit_s"] > 0
    assert set(result["render_frame_ms"]) == {"draw", "strip", "encode", "whole"}
    assert not list(tmp_path.iterdir())  # nothing left behind where it ran


def test_bench_refuses_a_too_short_run(capsys):
    from server.cli import main

    assert main(["bench", "--seconds", "1"]) == 2
    assert "--seconds must be at least 3" in capsys.readouterr().err
    assert main(["bench", "--replay-runs", "0"]) == 2
    assert "--replay-runs must be at least 1" in capsys.readouterr().err
    assert main(["bench", "--phantom-seconds", "7"]) == 2
    assert "--phantom-seconds must be at least 8" in capsys.readouterr().err
    assert main(["bench", "--phantom-seconds", "nan"]) == 2
    assert "--phantom-seconds must be at least 8" in capsys.readouterr().err
