"""A real `trep serve` on free loopback ports, for the benchmarks and the soak: started,
waited on until healthy, asked over HTTP, stopped (with its control process)."""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from collections.abc import Callable
from pathlib import Path
from types import TracebackType
from typing import Any

from server.errors import TrepError

DEADMAN = 4


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def pad_frame(seq: int, t: float, deadman: bool) -> str:
    """One browser-like input message: sticks on slow sines while the deadman is held."""
    b = [0.0] * 17
    b[DEADMAN] = 1.0 if deadman else 0.0
    ax = [0.6 * math.sin(1.3 * t), 0.6 * math.cos(0.9 * t), 0.0, 0.0] if deadman else [0.0] * 4
    return json.dumps({"type": "input", "seq": seq, "t": t * 1e3, "axes": ax, "buttons": b})


class PageClient(threading.Thread):
    """A websocket client like a console page: sends its pad at 60 Hz, reads telemetry."""

    def __init__(
        self,
        url: str,
        drive: bool,
        stop: threading.Event,
        on_telemetry: Callable[[dict[str, Any]], None] | None = None,
    ) -> None:
        super().__init__(daemon=True)
        self.url, self.drive, self.stop = url, drive, stop
        self.on_telemetry = on_telemetry
        self.sent = 0
        self.telemetry = 0
        self.t_first = self.t_last = 0.0
        self.error: str | None = None
        self.ready = threading.Event()

    def run(self) -> None:
        from websockets.sync.client import connect

        try:
            with connect(self.url, open_timeout=10, max_size=2**22) as ws:
                json.loads(ws.recv(timeout=10))  # hello
                reader = threading.Thread(target=self._read, args=(ws,), daemon=True)
                reader.start()
                self.ready.set()
                t0 = next_t = time.monotonic()
                seq = 0
                while not self.stop.is_set():
                    t = time.monotonic() - t0
                    seq += 1
                    # Released for the first 0.3 s (arms the loop), then one second in 20.
                    held = self.drive and t > 0.3 and (t % 20.0) < 19.0
                    ws.send(pad_frame(seq, t, held))
                    self.sent = seq
                    next_t += 1 / 60
                    time.sleep(max(0.0, next_t - time.monotonic()))
                reader.join(2.0)
        except Exception as exc:  # reported in the result, never hidden
            self.error = f"{type(exc).__name__}: {exc}"
            self.ready.set()

    def _read(self, ws: Any) -> None:
        while not self.stop.is_set():
            try:
                msg = json.loads(ws.recv(timeout=1.0))
            except TimeoutError:
                continue
            except Exception:
                return
            if msg.get("type") == "telemetry":
                now = time.monotonic()
                if self.telemetry == 0:
                    self.t_first = now
                self.t_last = now
                self.telemetry += 1
                if self.on_telemetry is not None:
                    self.on_telemetry(msg)

    def telemetry_hz(self) -> float:
        span = self.t_last - self.t_first
        return (self.telemetry - 1) / span if span > 0 else 0.0


class LocalConsole:
    """`with LocalConsole(lifetime_s) as c:` a console on the sim plant, recording into a
    temporary folder that goes with it."""

    def __init__(self, lifetime_s: float, *args: str, env: dict[str, str] | None = None) -> None:
        self.port, self.viser_port = free_port(), free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.ws_url = f"ws://127.0.0.1:{self.port}/ws"
        self.folder = Path(tempfile.mkdtemp(prefix="trep-run-"))
        self.log_path = self.folder / "serve.log"
        trep = shutil.which("trep") or str(Path(sys.executable).with_name("trep"))
        env = dict(os.environ, **(env or {}), TREP_MAX_LIFETIME_S=str(lifetime_s))
        self.started = time.monotonic()
        self.startup_s = float("nan")  # `trep serve` to a healthy /api/health
        with self.log_path.open("w") as log:  # the child holds its own copy of the handle
            self.proc = subprocess.Popen(
                [
                    trep,
                    "serve",
                    "--port",
                    str(self.port),
                    "--viser-port",
                    str(self.viser_port),
                    "--recordings",
                    str(self.folder / "recordings"),
                    *args,
                ],
                env=env,
                stdout=log,
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )

    def __enter__(self) -> LocalConsole:
        try:
            self.wait_healthy()
        except BaseException:
            self.stop()
            raise
        self.startup_s = time.monotonic() - self.started
        return self

    def __exit__(
        self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.stop()

    def last_words(self) -> str:
        """The server's first error (or its last line): why it stopped or never served."""
        try:
            lines = [ln.strip() for ln in self.log_path.read_text().splitlines() if ln.strip()]
        except OSError:
            return "(no log)"
        said = [ln for ln in lines if ln.startswith("ERROR ")] or lines[-1:] or ["(no log)"]
        return said[0].removeprefix("ERROR ").partition(": ")[2] or said[0]

    def get(self, path: str, timeout: float = 5.0) -> Any:
        with urllib.request.urlopen(self.url + path, timeout=timeout) as r:
            return json.load(r)

    def post(self, path: str, timeout: float = 30.0) -> Any:
        return self.send("POST", path, None, timeout)

    def send(self, method: str, path: str, body: Any = None, timeout: float = 30.0) -> Any:
        data = None if body is None else json.dumps(body).encode()
        req = urllib.request.Request(
            self.url + path, data, {"Content-Type": "application/json"}, method=method
        )
        with urllib.request.urlopen(req, timeout=timeout) as r:
            return json.load(r)

    def download(self, path: str, dest: Path, timeout: float = 600.0) -> Path:
        with urllib.request.urlopen(self.url + path, timeout=timeout) as r, dest.open("wb") as f:
            shutil.copyfileobj(r, f, 1 << 20)
        return dest

    def wait_healthy(self, timeout: float = 60.0) -> None:
        t_end = time.monotonic() + timeout
        while True:
            if self.proc.poll() is not None:
                # (its own words: the log goes with its folder)
                raise TrepError(f"trep serve exited: {self.last_words()}")
            try:
                if self.get("/api/health", 1.0)["status"] == "ok":
                    return
            except OSError:
                pass
            if time.monotonic() > t_end:
                raise TrepError(f"trep serve did not become healthy: {self.last_words()}")
            time.sleep(0.05)  # (start-up is a §9 figure: measured to this step)

    def stop(self, keep: bool = False) -> None:
        stop_group(self.proc)
        if not keep:
            shutil.rmtree(self.folder, ignore_errors=True)


def stop_group(proc: subprocess.Popen, timeout: float = 15.0) -> None:
    """SIGTERM a server started in its own session (a clean stop), SIGKILL if it hangs;
    then make sure nothing of its session (the control process) is left."""
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(5)
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass


def cpu_steal() -> tuple[int, int]:
    """(steal, total) CPU time in clock ticks since boot, from /proc/stat: the time the
    hypervisor ran something else while this VM wanted its CPUs."""
    try:
        fields = Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:9]
        values = [int(v) for v in fields]
        return values[7], sum(values)
    except (OSError, ValueError, IndexError):
        return 0, 0


def steal_ratio(before: tuple[int, int], after: tuple[int, int]) -> float:
    total = after[1] - before[1]
    return (after[0] - before[0]) / total if total > 0 else float("nan")


def rss_mb(pid: int) -> float:
    """Resident memory of a process in MB (VmRSS), NaN when it is gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return float("nan")
