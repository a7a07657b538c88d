"""The live phantom's re-sync rate through a round trip (2 s unless given), in a
console driven by a scripted page: three 6 s windows, each printed as one JSON line.

    .venv/bin/python -m tests.console.phantom_rate [ROUND_TRIP_S [PRESET]]

Not a test: a measurement, for before/after figures (load the machine beside it to see
what contention does, e.g. three `python3 -c "while True: pass"`)."""

from __future__ import annotations

import json
import sys
import tempfile
import time
from pathlib import Path

from fastapi.testclient import TestClient

from tests.console.test_phantom_live import _drive, _release
from tests.serve_util import console_app


def main(round_trip_s: float, preset: str | None) -> None:
    app = console_app(Path(tempfile.mkdtemp()))
    with TestClient(app) as client:
        if preset is not None:
            client.put("/api/modes", json={"preset": preset}).raise_for_status()
        half = round_trip_s / 2
        client.put("/api/link", json={"up_s": half, "down_s": half})
        with client.websocket_connect("/ws") as ws:
            ws.receive_json()
            seq = _drive(ws, max(2.0, half + 1.0), _release(ws, 1))
            for _ in range(3):
                t0 = time.monotonic()
                h0 = client.get("/api/health").json()["phantom"]
                r0 = h0["resyncs"]
                seq = _drive(ws, 6.0, seq)
                h = client.get("/api/health").json()["phantom"]
                rate = (h["resyncs"] - r0) / (time.monotonic() - t0)
                keep = ("cycle_ms_p50", "cycle_ms_max", "worker_cpu_share", "resync_cpu_ms")
                held = {k: h["resyncs_held"][k] - h0["resyncs_held"][k] for k in h["resyncs_held"]}
                confirmed = h["resyncs_confirmed"] - h0["resyncs_confirmed"]
                line = {"resyncs_per_s": round(rate, 2), "confirmed": confirmed, "held": held}
                line |= {k: h[k] for k in keep}
                sys.stdout.write(json.dumps(line) + "\n")
            _release(ws, seq)


if __name__ == "__main__":
    args = sys.argv[1:]
    main(float(args[0]) if args else 2.0, args[1] if len(args) > 1 else None)
