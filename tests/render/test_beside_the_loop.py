"""A video rendered beside a drive (SPEC §7): the loop keeps its rate.  The render runs
niced in a process of its own; the loop's overruns while it runs are held to the §9
target, measured side by side with the same drive before it."""

from __future__ import annotations

import threading
import time

import pytest

from server.tools.launch import LocalConsole, PageClient


def _overruns(console: LocalConsole) -> tuple[float, float]:
    st = console.get("/api/state")["status"]
    return st["overruns"], st["loop_tick"]


@pytest.mark.wallclock("the loop's overruns on a shared 2-core VM beside the suite's others")
def test_the_loop_keeps_its_rate_while_a_video_renders():
    with LocalConsole(300) as console:
        stop = threading.Event()
        page = PageClient(console.ws_url, True, stop)
        page.start()
        assert page.ready.wait(15)
        time.sleep(6.0)  # released, then driving: a recording of a few seconds
        o0, k0 = _overruns(console)
        time.sleep(4.0)
        o1, k1 = _overruns(console)
        rec = console.get("/api/health")["recording"]["recording"]
        job = console.post(f"/api/recordings/{rec}/video")
        assert job["state"] == "running"
        t_end = time.monotonic() + 120
        while (job := console.get(f"/api/recordings/{rec}/video"))["state"] == "running":
            assert time.monotonic() < t_end
            time.sleep(0.5)
        o2, k2 = _overruns(console)
        stop.set()
        page.join(3.0)
    assert job["state"] == "done", job
    before = (o1 - o0) / max(k1 - k0, 1)
    during = (o2 - o1) / max(k2 - k1, 1)
    assert k2 - k1 > 3000  # the render took seconds of loop ticks
    assert during <= 0.001, (before, during)
