"""The calibration run in Chromium (SPEC §14): refused while the e-stop is on, ended by
an e-stop with its recording kept, and from "Calibrate" to "Use fitted model" on a
sim plant that differs from what the controllers believe."""

from __future__ import annotations

import os
import time
import urllib.error
from pathlib import Path

import pytest

from tests.browser.conftest import reset_home
from tests.serve_util import ServerProcess

RUN_S = 24.0  # a short run (SPEC's is 60-120 s): the flow, not the figures, is tested
# The page waits while the server fits (80 s alone, past 150 s beside the suite's heaviest
# tests on the other worker): not a wedged Chromium, so the watchdog waits longer here.
WEDGED_S = 300.0


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    os.environ["TREP_CALIBRATION_S"] = str(RUN_S)
    try:
        srv = ServerProcess(tmp_path_factory.mktemp("serve") / "serve.log", 900,
                            "--plant-model", "testbed-like")  # fmt: skip
    finally:
        del os.environ["TREP_CALIBRATION_S"]
    srv.wait_healthy()
    yield srv
    srv.stop()


def _refused(server: ServerProcess, action: str) -> str:
    with pytest.raises(urllib.error.HTTPError) as err:
        server.send("POST", "/api/calibration", {"action": action})
    assert err.value.code == 409
    return err.value.read().decode()


def _texts(server: ServerProcess) -> list[str]:
    return [e["text"] for e in server.get("/api/events?after=0") if e["kind"] == "calibration"]


def test_refused_under_an_e_stop_and_ended_by_one_keeping_its_recording(server):
    reset_home(server)
    server.post("/api/estop")
    assert "e-stop is on" in _refused(server, "start")
    assert server.get("/api/calibration")["state"] == "idle"
    assert "nothing to use" in _refused(server, "use")
    reset_home(server)
    st = server.send("POST", "/api/calibration", {"action": "start"})
    assert st["state"] == "running" and st["recording"]
    assert "already running" in _refused(server, "start")
    time.sleep(3.0)  # under way: the arms home, then the excitation
    server.post("/api/estop")
    t_end = time.monotonic() + 5
    while (got := server.get("/api/calibration"))["state"] == "running":
        assert time.monotonic() < t_end
        time.sleep(0.1)
    assert got["state"] == "failed" and "e-stop" in got["reason"], got
    assert st["recording"] in {r["id"] for r in server.get("/api/recordings")}
    texts = _texts(server)
    assert any(t.startswith("calibration run:") for t in texts)
    assert any(t.startswith("calibration failed") and "e-stop" in t for t in texts)
    reset_home(server)


def test_calibrate_to_use_in_the_page(server, browser):
    reset_home(server)
    ctx = browser.new_context(viewport={"width": 1400, "height": 900})
    page = ctx.new_page()
    try:
        page.goto(server.url)
        page.click("#calibration summary")
        # the panel wired (the page's modules load after its first answers)
        page.wait_for_function("document.getElementById('cal-state').textContent.length > 0",
                               timeout=30_000)  # fmt: skip
        page.click("#cal-start")
        page.wait_for_function("document.getElementById('cal-state').textContent"
                               ".includes('exciting the robot')", timeout=10_000)  # fmt: skip
        assert page.is_disabled("#cal-start") and page.is_disabled("#cal-use")
        # the controllers believe trep, the plant runs testbed-like: the fit watched live
        # says so while the run excites it (SPEC §14)
        page.wait_for_function("document.body.innerText.includes('the model no longer fits "
                               "the robot')", timeout=30_000)  # fmt: skip
        # (the fit's time is the benchmark's; here only that it ends: beside the suite's
        # heaviest tests it took past 150 s in two full runs)
        page.wait_for_function("document.getElementById('cal-state').textContent"
                               ".includes('fitted')", timeout=270_000)  # fmt: skip
        rows = page.eval_on_selector_all(
            "#cal-table tbody tr", "rs => rs.map(r => [r.dataset.param, "
            "...[...r.cells].map(c => c.textContent)])")  # fmt: skip
        by = {r[0]: r[1:] for r in rows}
        # the testbed-like beam is 310 N/m against the 293 believed: the fit says so,
        # with its interval, beside the nominal value
        k = by["base.stiffness"]
        assert k[3] == "293.0" and abs(float(k[1]) - 310.0) < 310 * 0.05, k
        lo, hi = (float(x) for x in k[2].split(" … "))
        assert lo < float(k[1]) < hi
        assert by["friction.u1"][5] in ("yes",) or "needs" in by["friction.u1"][5]
        starts = server.get("/api/health")["control"]["starts"]
        assert page.is_enabled("#cal-use")
        page.click("#cal-use")
        page.wait_for_function("document.getElementById('cal-used').textContent"
                               ".includes('restarted')", timeout=20_000)  # fmt: skip
        assert any("is in use" in t for t in _texts(server))
        fits = [e["text"] for e in server.get("/api/events?after=0") if e["kind"] == "fit"]
        assert fits and fits[0].startswith("the model no longer fits the robot")
        folder = server.get("/api/calibration")["folder"]
        assert folder.startswith(str(server.recordings / "models"))
        assert 'model="trep-identified"' in (Path(folder) / "model.xml").read_text()
        assert server.get("/api/health")["control"]["starts"] == starts + 1
        assert page.inner_text("#cal-error") == ""
    finally:
        ctx.close()
