"""Recordings in the console, in a real headless Chromium with a faked pad: a driven
session is recorded, downloads (MCAP and CSV) read back complete, renames, replays
with pause and stop, and deletes; the live recording cannot be deleted."""

from __future__ import annotations

import io
import json
import time

import polars as pl
import pytest
from mcap.reader import make_reader

from tests.browser.conftest import moving
from tests.conftest import ARTIFACTS, report

PULL = (0.0, 0.8, 0.0, 0.0)
DEADMAN = 4


def _rows(c):
    return c.page.locator("#rec-list .rec-item")


def _row(c, rec_id: str):
    return c.page.locator(f'#rec-list .rec-item[data-id="{rec_id}"]')


@pytest.mark.wallclock("a real browser on a shared VM: a 100 ms stall makes input stale")
def test_a_driven_session_is_recorded_downloaded_renamed_replayed_and_deleted(
    console, server, tmp_path
):
    c = console.open()
    c.pad((0, 0, 0, 0), [])
    time.sleep(0.2)
    c.pad(PULL, [DEADMAN])
    c.wait_state(moving, timeout=10.0)
    time.sleep(0.8)
    c.pad((0, 0, 0, 0), [])
    time.sleep(6.0)  # a quiet tail, so the replay below lasts long enough to pause

    # the live recording is shown as such and cannot be deleted
    t_end = time.monotonic() + 15
    while (live_id := server.get("/api/health")["recording"]["recording"]) is None:
        assert time.monotonic() < t_end, server.get("/api/health")  # a session is recorded
        time.sleep(0.2)
    _row(c, live_id).wait_for(timeout=5_000)
    assert "live" in _row(c, live_id).get_attribute("class")
    assert _row(c, live_id).locator('button[data-act="delete"]').is_disabled()
    # each recording says the model it was made on (it replays on that one only, #35)
    assert _row(c, live_id).locator(".rec-model").inner_text() == "2-link"
    assert c.page.locator("#rec-live").inner_text().startswith("● REC")

    # end the session: the recording is complete, and a new one begins
    server.post("/api/control/restart")
    item = f"document.querySelector('#rec-list .rec-item[data-id=\"{live_id}\"]')"
    c.page.wait_for_function(f"!{item}.classList.contains('live')", timeout=10_000)
    ticks = server.get(f"/api/recordings/{live_id}")["ticks"]
    assert ticks > 1000

    # downloads, through the links the operator clicks
    row = _row(c, live_id)
    with c.page.expect_download() as dl:
        row.locator("a", has_text="MCAP").click()
    mcap_path = tmp_path / dl.value.suggested_filename
    dl.value.save_as(mcap_path)
    with c.page.expect_download() as dl:
        row.locator("a", has_text="CSV").click()
    csv_path = tmp_path / dl.value.suggested_filename
    dl.value.save_as(csv_path)
    assert mcap_path.suffix == ".mcap" and csv_path.suffix == ".csv"
    with mcap_path.open("rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        topics = {ch.topic: ch for ch in summary.channels.values()}
        assert {"/state", "/input", "/modes", "/events", "/tf", "/scene"} <= set(topics)
        # JSON-schema channels for the data, Foxglove's protobuf ones for the robot in 3D
        assert {s.encoding for s in summary.schemas.values()} == {"jsonschema", "protobuf"}
        counts = summary.statistics.channel_message_counts
        assert counts[topics["/state"].id] == ticks
        inputs = [json.loads(m.data) for _s, _c, m in reader.iter_messages(topics=["/input"])]
    assert inputs and inputs[-1]["source"] == "gamepad"
    held = [(i["seq"], i["buttons"][DEADMAN], i["axes"][1]) for i in inputs]
    assert any(d == 1.0 and a == 0.8 for _s, d, a in held), (len(held), held[:5], held[-5:])
    for client in {i["client"] for i in inputs}:  # each page's frames, in its order
        seqs = [i["seq"] for i in inputs if i["client"] == client]
        assert seqs == sorted(seqs)
    frame = pl.read_csv(io.BytesIO(csv_path.read_bytes()))
    assert frame.height == ticks and frame["deadman"].max() == 1
    # when the push came in the recording: the session began with the server, so the
    # page's load put it 10-20 s in on a slow host (the replay below runs in real time)
    push_s = float(frame.filter(pl.col("deadman") == 1)["t"][0])
    report(
        "browser-recording",
        {"ticks": ticks, "input_messages": len(inputs), "mcap_bytes": mcap_path.stat().st_size},
    )

    # rename in place
    row.locator('button[data-act="rename"]').click()
    box = row.locator("input.rename")
    box.fill("pull test, run 1")
    box.press("Enter")
    c.page.wait_for_function(
        f"document.querySelector('#rec-list .rec-item[data-id=\"{live_id}\"] .name')"
        ".textContent.includes('pull test, run 1')",
        timeout=5_000,
    )
    assert server.get(f"/api/recordings/{live_id}")["name"] == "pull test, run 1"

    # replay through a preset: the arm moves as recorded; pause, then stop
    c.page.select_option("#replay-preset", "sc")
    row.locator('button[data-act="replay"]').click()
    c.page.locator("#replay-bar").wait_for(state="visible", timeout=5_000)
    assert "pull test, run 1" in c.page.locator("#replay-name").inner_text()
    c.wait_state(moving, timeout=push_s + 10.0)  # the recorded push, with the pad idle
    c.page.click("#replay-pause")
    progress = float(c.page.locator("#replay-progress").get_attribute("value") or 0)
    assert 0 < progress < 1
    c.shot("replay")
    c.page.wait_for_function("document.querySelector('#replay-pause').textContent === 'Resume'")
    assert server.get("/api/replay")["state"] == "paused"
    c.page.click("#replay-stop")
    c.page.locator("#replay-bar").wait_for(state="hidden", timeout=5_000)
    assert server.get("/api/replay")["state"] == "stopped"

    # compare presets on it: progress, then the report opens from its link
    live_cmp = _row(c, server.get("/api/health")["recording"]["recording"]).locator(
        'button[data-act="compare"]'
    )  # the live one too: what it holds up to now (SPEC §7)
    assert live_cmp.is_enabled() and "up to now" in live_cmp.get_attribute("title")
    row.locator('button[data-act="compare"]').click()
    link = row.locator("a.cmp", has_text="report")
    link.wait_for(timeout=120_000)
    with c.page.context.expect_page() as opened:
        link.click()
    page = opened.value
    page.wait_for_load_state()
    assert "Preset comparison" in page.locator("h1").inner_text()
    assert page.locator("table tr").count() == 1 + 9  # the header and every preset
    page.wait_for_function(  # both plots load from the recording's folder
        "document.images.length === 2 && "
        "[...document.images].every((i) => i.complete && i.naturalWidth > 0)",
        timeout=10_000,
    )
    page.screenshot(path=str(ARTIFACTS / "browser-compare-report.png"))
    page.close()

    # sweep a small grid on it from the form: a bad value refused with its reason first
    c.page.locator("#sweep-form summary").click()
    form = {"#sweep-presets": "vs-upper", "#sweep-k1": "vs.gain", "#sweep-v1": "15,-3",
            "#sweep-k2": "sc.b0", "#sweep-v2": "80,120"}  # fmt: skip
    for field, value in form.items():
        c.page.fill(field, value)
    assert c.page.locator('#sweep-keys option[value="vs.gain"]').count() == 1  # the form's keys
    row.locator('button[data-act="sweep"]').click()
    c.page.locator("#rec-error", has_text="--grid vs.gain=-3").wait_for(timeout=5_000)
    c.page.fill("#sweep-v1", "15,25")
    row.locator('button[data-act="sweep"]').click()
    link = row.locator("a.cmp", has_text="sweep report")
    link.wait_for(timeout=120_000)
    assert c.page.locator("#rec-error").inner_text() == ""
    with c.page.context.expect_page() as opened:
        link.click()
    page = opened.value
    page.wait_for_load_state()
    assert "Parameter sweep" in page.locator("h1").inner_text()
    page.wait_for_function(  # a heat map per figure, from the recording's folder
        "document.images.length === 3 && "
        "[...document.images].every((i) => i.complete && i.naturalWidth > 0)",
        timeout=10_000,
    )
    page.screenshot(path=str(ARTIFACTS / "browser-sweep-report.png"), full_page=True)
    page.close()

    # delete takes a second click
    delete = row.locator('button[data-act="delete"]')
    delete.click()
    assert delete.inner_text() == "Delete? click again"
    assert live_id in [r["id"] for r in server.get("/api/recordings")]
    delete.click()
    _row(c, live_id).wait_for(state="detached", timeout=5_000)
    assert live_id not in [r["id"] for r in server.get("/api/recordings")]
    assert _rows(c).count() >= 1  # the live one is still listed
    # (Chromium logs the refused grid's answer, the one 422 above, as a failed load)
    refused = [e for e in c.errors() if "status of 422" in e[1]]
    assert len(refused) == 1 and [e for e in c.errors() if e not in refused] == [], c.errors()
