"""A session through a space link (SPEC §12) renders its phantom (SPEC §7): the console
records the phantom as the ground showed it, and the video draws it, translucent,
where the arms were foretold to be."""

from __future__ import annotations

import time
import urllib.request

import numpy as np
import pytest
from websockets.sync.client import connect

from server.render.source import load
from tests.serve_util import ServerProcess, drive

PUSH = (0.0, 0.6, 0.0, 0.0)  # the tip comes in from the stretched home


@pytest.mark.wallclock("a live session through an emulated link on a shared VM")
def test_a_linked_session_records_its_phantom_and_the_video_draws_it(tmp_path):
    import imageio.v3 as iio

    srv = ServerProcess(tmp_path / "serve.log", 300, "--link-delay", "1.0")
    try:
        srv.wait_healthy()
        with connect(f"ws://127.0.0.1:{srv.port}/ws", open_timeout=10) as ws:
            ws.recv()
            seq = drive(ws.send, 1, 0.5)
            seq = drive(ws.send, seq, 3.0, PUSH, deadman=True)
            drive(ws.send, seq, 2.0)
        rec = srv.get("/api/health")["recording"]["recording"]
        srv.post("/api/control/restart")  # the session ends: its recording is complete
        src = load(srv.recordings / rec)
        assert src.phantom is not None and len(src.phantom) > 20
        # foretold, so ahead of the state: the phantom's tip leads the recorded one
        assert np.ptp(src.phantom[:, 6]) + np.ptp(src.phantom[:, 7]) > 0.01
        # and its band (SPEC §12), as the ground showed it: drawn at the tips
        band = src.phantom[:, 10]
        assert np.isfinite(band).sum() > 10 and np.nanmax(band) >= 0.0, band
        srv.post(f"/api/recordings/{rec}/video")
        t_end = time.monotonic() + 120
        while (job := srv.get(f"/api/recordings/{rec}/video"))["state"] == "running":
            assert time.monotonic() < t_end
            time.sleep(0.5)
        assert job["state"] == "done", job
        out = tmp_path / "v.mp4"
        with urllib.request.urlopen(srv.url + job["video"], timeout=30) as r:
            out.write_bytes(r.read())
        frames = np.stack(list(iio.imiter(out)))
        green = [int(np.sum((f[..., 1] > f[..., 0] + 40) & (f[..., 1] > f[..., 2] + 20)))
                 for f in frames]  # fmt: skip
        assert max(green) > 50  # (a session without a link has none: test_render)
    finally:
        srv.stop()
