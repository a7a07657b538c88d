"""Run a real `trep serve` (uvicorn + control process + 3D view) on free loopback
ports for a test; it stops with the test, and by itself after max_lifetime_s."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

from server.tools.launch import free_port, stop_group


def console_app(recordings: Path, **settings):
    """The real app (control process included; no 3D view) for FastAPI's TestClient."""
    from server.console.app import create_app
    from server.console.settings import Settings

    return create_app(
        Settings(port=free_port(), viser_port=free_port(), recordings=recordings, **settings),
        scene=False,
    )


def guard_of(app):
    """The app's access guard (the outermost ASGI layer of ours), for tests to reset."""
    from server.console.auth import Guard

    layer = app.middleware_stack
    while layer is not None and not isinstance(layer, Guard):
        layer = getattr(layer, "app", None)
    assert layer is not None
    return layer


class ServerProcess:
    def __init__(self, log_path: Path, lifetime_s: float = 600.0, *args: str) -> None:
        self.port, self.viser_port = free_port(), free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        trep = shutil.which("trep") or str(Path(sys.executable).with_name("trep"))
        env = dict(os.environ, TREP_MAX_LIFETIME_S=str(lifetime_s))
        self.log_path = log_path
        self.token = args[args.index("--token") + 1] if "--token" in args else None
        if "--recordings" not in args:  # never into the project's own folder
            self.recordings = log_path.parent / "recordings"
            args = (*args, "--recordings", str(self.recordings))
        else:
            self.recordings = Path(args[args.index("--recordings") + 1])
        with log_path.open("w") as log:  # the child holds its own copy of the handle
            self.proc = subprocess.Popen(
                [trep, "serve", "--port", str(self.port), "--viser-port", str(self.viser_port),
                 *args],
                env=env,
                stdout=log,
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )  # fmt: skip

    def _headers(self) -> dict[str, str]:
        return {"authorization": f"Bearer {self.token}"} if self.token else {}

    def get(self, path: str, timeout: float = 5.0):
        req = urllib.request.Request(self.url + path, headers=self._headers())
        with urllib.request.urlopen(req, timeout=timeout) as r:
            return json.load(r)

    def post(self, path: str, timeout: float = 20.0):
        req = urllib.request.Request(self.url + path, method="POST", headers=self._headers())
        with urllib.request.urlopen(req, timeout=timeout) as r:
            return json.load(r)

    def send(self, method: str, path: str, body: dict | None = None, timeout: float = 20.0):
        """A JSON request (PUT, PATCH, POST with a body...); the JSON answer."""
        data = json.dumps(body).encode() if body is not None else None
        headers = {**self._headers(), "content-type": "application/json"}
        req = urllib.request.Request(self.url + path, data=data, method=method, headers=headers)
        with urllib.request.urlopen(req, timeout=timeout) as r:
            return json.load(r)

    def wait_healthy(self, timeout: float = 60.0, require_ok: bool = True) -> dict:
        """Until /api/health says ok (or, with require_ok=False, the loop runs)."""
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end:
            if self.proc.poll() is not None:
                raise RuntimeError(f"trep serve exited: {self.log()}")
            try:
                h = self.get("/api/health", timeout=1.0)
                if h["status"] == "ok" or (not require_ok and h["control"]["running"]):
                    return h
            except OSError:
                pass
            time.sleep(0.2)
        raise TimeoutError(f"trep serve not healthy after {timeout} s: {self.log()}")

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")[-4000:]

    def stop(self) -> None:
        stop_group(self.proc, timeout=10.0)


def replay_of(client, rec_id: str, tmp_path: Path, preset: str = "sc"):
    """A recording's CSV as the console serves it (a DataFrame), its MCAP saved, and
    that MCAP replayed through `preset` by `trep replay` (rows, as an array): what a
    bit-exact replay test compares."""
    import io

    import polars as pl

    from server.cli import main

    recorded = pl.read_csv(io.BytesIO(client.get(f"/api/recordings/{rec_id}.csv").content))
    path = tmp_path / f"{rec_id}.mcap"
    path.write_bytes(client.get(f"/api/recordings/{rec_id}.mcap").content)
    out = tmp_path / f"{rec_id}-replayed.csv"
    # SPEC §8.1: trep replay REC.mcap --preset NAME --out OUT.csv
    assert main(["replay", str(path), "--preset", preset, "--out", str(out), "-q"]) == 0
    return recorded, path, pl.read_csv(out).to_numpy()


def job_done(get, timeout: float) -> dict:
    """A console job's state (a compare, a sweep: `get()` fetches it) once it no longer
    runs; the test fails with its last state after `timeout` s."""
    t_end = time.monotonic() + timeout
    while (st := get())["state"] == "running":
        assert time.monotonic() < t_end, f"still running after {timeout:g} s: {st}"
        time.sleep(0.3)
    return st


def pad_frame(seq: int, axes=(0.0, 0.0, 0.0, 0.0), deadman: bool = False) -> str:
    """One websocket input message, as a page sends it (LB = button 4 is the deadman)."""
    b = [0.0] * 17
    b[4] = 1.0 if deadman else 0.0
    return json.dumps(
        {
            "type": "input",
            "seq": seq,
            "t": seq * 10.0,
            "axes": list(axes),
            "buttons": b,
            "source": "gamepad",
        }
    )


def drive(send, seq: int, seconds: float, axes=(0.0, 0.0, 0.0, 0.0), deadman=False) -> int:
    """Pad frames at 100 Hz through `send` (ws.send / ws.send_text); the next seq."""
    t_end = time.monotonic() + seconds
    while time.monotonic() < t_end:
        send(pad_frame(seq, axes, deadman))
        seq += 1
        time.sleep(0.01)
    return seq
