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
import time
import urllib.request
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


class LocalConsole:
    """`with LocalConsole(lifetime_s) as c:` a console on the sim plant, recording into a
    temporary folder that goes with it."""

    def __init__(self, lifetime_s: float, *args: str) -> None:
        self.port, self.viser_port = free_port(), free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.ws_url = f"ws://127.0.0.1:{self.port}/ws"
        self.folder = Path(tempfile.mkdtemp(prefix="trep-run-"))
        self.log_path = self.folder / "serve.log"
        trep = shutil.which("trep") or str(Path(sys.executable).with_name("trep"))
        env = dict(os.environ, TREP_MAX_LIFETIME_S=str(lifetime_s))
        self.proc = subprocess.Popen(
            [
                trep, "serve", "--port", str(self.port), "--viser-port", str(self.viser_port),
                "--recordings", str(self.folder / "recordings"), *args,
            ],
            env=env,
            stdout=self.log_path.open("w"),
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )  # fmt: skip

    def __enter__(self) -> LocalConsole:
        try:
            self.wait_healthy()
        except BaseException:
            self.stop()
            raise
        return self

    def __exit__(
        self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.stop()

    def get(self, path: str, timeout: float = 5.0) -> Any:
        with urllib.request.urlopen(self.url + path, timeout=timeout) as r:
            return json.load(r)

    def post(self, path: str, timeout: float = 30.0) -> Any:
        req = urllib.request.Request(self.url + path, method="POST")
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
                raise TrepError(f"trep serve exited: see {self.log_path}")
            try:
                if self.get("/api/health", 1.0)["status"] == "ok":
                    return
            except OSError:
                pass
            if time.monotonic() > t_end:
                raise TrepError(f"trep serve did not become healthy: see {self.log_path}")
            time.sleep(0.2)

    def stop(self, keep: bool = False) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(15)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(5)
        if not keep:
            shutil.rmtree(self.folder, ignore_errors=True)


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
