"""A recording's video from the page (SPEC §7): the "video" action renders the live
recording up to now in the background, one at a time (a second ask is refused with
its reason), and the MP4 is served with its type and by ranges, so Chromium's
<video> plays it and seeks in it."""

from __future__ import annotations

import time
import urllib.error
import urllib.request

import pytest


def _live(server) -> str:
    t_end = time.monotonic() + 15
    while (rec := server.get("/api/health")["recording"]["recording"]) is None:
        assert time.monotonic() < t_end
        time.sleep(0.2)
    return rec


def test_the_video_action_renders_a_served_seekable_mp4(console, server):
    c = console.open()
    time.sleep(3.0)  # a few seconds of the live session
    rec = _live(server)
    row = c.page.locator(f'#rec-list .rec-item[data-id="{rec}"]')
    row.locator('button[data-act="video"]').click()
    row.locator("text=rendering").wait_for(timeout=10_000)
    with pytest.raises(urllib.error.HTTPError) as err:  # one render at a time
        server.post(f"/api/recordings/{rec}/video")
    assert err.value.code == 409 and "being rendered" in err.value.read().decode()
    link = row.locator("a.video-link")
    link.wait_for(timeout=120_000)
    href = link.get_attribute("href")
    assert href == f"/api/recordings/{rec}/video.mp4"
    req = urllib.request.Request(server.url + href, headers={"Range": "bytes=0-99"})
    with urllib.request.urlopen(req, timeout=10) as r:
        assert r.status == 206 and r.headers["Content-Type"] == "video/mp4"
        assert len(r.read()) == 100
    page = c.page.context.new_page()
    page.goto(server.url + "/api/health")  # same origin, a blank document
    page.set_content(f'<video id="v" src="{server.url}{href}" muted preload="auto"></video>')
    page.wait_for_function("document.getElementById('v').readyState >= 1", timeout=20_000)
    duration = page.evaluate("document.getElementById('v').duration")
    assert duration >= 2.0
    page.evaluate("""(t) => new Promise((ok) => { const v = document.getElementById('v');
        v.addEventListener('seeked', () => ok(), { once: true }); v.currentTime = t; })""",
                  duration / 2)  # fmt: skip
    at = page.evaluate("document.getElementById('v').currentTime")
    assert abs(at - duration / 2) < 0.5
    page.close()
    assert c.errors() == []
