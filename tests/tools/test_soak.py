"""The soak's short version (`trep soak --minutes 10` is the full one, SPEC §9/§10):
a live console with a 60 Hz operator client, five viewers and recording on, then
the soak's own checks.  Overruns are the soak's and the bench's figure to meet; on
the shared CI VM the hypervisor steals CPU (measured and reported), and the other
test worker's Chromium shares the two cores, so here the overrun ratio and the API's
answer time (the soak's ≤ 1 s) only guard against a collapse."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from server.tools.soak import run_soak
from tests.conftest import report


@pytest.mark.wallclock("a loaded console for a fixed wall-clock time")
def test_short_soak_holds_memory_records_everything_and_serves_every_page():
    r = run_soak(20.0, 5, lambda m: None)
    report("soak_short", {k: v for k, v in r.items() if k != "samples"})
    checks = r["checks"]
    for name, ok in checks.items():
        if name not in ("overruns", "server_answered"):
            # (the figures that say why first: pytest cuts a long message short)
            why = {k: r[k] for k in ("recording", "control", "telemetry_hz_min", "page_errors")}
            assert ok, repr((name, why, {k: v for k, v in r.items() if k != "samples"}))
    assert r["overrun_ratio"] <= 0.25
    assert r["answer_s_max"] <= 5.0, r["answer_s_max"]
    assert len(r["samples"]) >= 4 and len(r["telemetry_hz_viewers"]) == 5
    rec = r["recording"]
    assert rec["ticks"] >= 19_000 and rec["mcap_input"] == rec["operator_frames_sent"] > 1000


@pytest.mark.wallclock("a loaded console for a fixed wall-clock time")
def test_soak_command_prints_progress_and_one_json_object_and_refuses_bad_arguments():
    trep = shutil.which("trep") or str(Path(sys.executable).with_name("trep"))
    bad = subprocess.run([trep, "soak", "--minutes", "0"], capture_output=True, text=True)
    assert bad.returncode == 2 and "--minutes must be" in bad.stderr
    proc = subprocess.run(
        [trep, "soak", "--minutes", "0.25", "--viewers", "1", "--json"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode in (0, 1), proc.stderr[-2000:]  # 1: a check failed (overruns here)
    result = json.loads(proc.stdout)
    assert "soak:" in proc.stderr  # progress while it runs
    assert proc.returncode == (0 if result["passed"] else 1)
    assert set(result["checks"]) >= {"memory_server", "overruns", "recording_state_complete"}
