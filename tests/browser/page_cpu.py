"""What one console page costs the machine: Chromium's CPU (per process kind) and the
server's, while the page sits idle, as a newcomer's first look does.

    .venv/bin/python -m tests.browser.page_cpu [off|2d|3d] [seconds]

It starts its own `trep serve` (sim plant) and Debian's Chromium, headless, at
1280x800.  Not a test: a measurement, for before/after figures (run each side in the
same session; the machine's load moves them)."""

from __future__ import annotations

import json
import sys
import tempfile
import time
from pathlib import Path

import psutil
from playwright.sync_api import sync_playwright

from tests.browser.conftest import CHROMIUM, FLAGS, VIEW_2D, VIEW_OFF, VIEW_ON
from tests.serve_util import ServerProcess

VIEWS = {"off": VIEW_OFF, "2d": VIEW_2D, "3d": VIEW_ON}


def _cpu_s(procs: list[psutil.Process]) -> dict[int, float]:
    out = {}
    for p in procs:
        try:
            t = p.cpu_times()
            out[p.pid] = t.user + t.system
        except psutil.Error:
            pass
    return out


def _kind(p: psutil.Process) -> str:
    try:
        return next((a[7:] for a in p.cmdline() if a.startswith("--type=")), "browser")
    except psutil.Error:
        return "gone"


def measure(view: str, seconds: float) -> dict[str, float]:
    srv = ServerProcess(Path(tempfile.mkdtemp()) / "serve.log", lifetime_s=seconds + 120)
    try:
        srv.wait_healthy()
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            page.add_init_script(VIEWS[view])
            page.goto(srv.url)
            page.wait_for_selector("#conn.ok", timeout=30_000)
            time.sleep(3.0)  # (past the page's start)
            chrome = [p for p in psutil.Process().children(recursive=True) if "chrom" in p.name()]
            kinds = {p.pid: _kind(p) for p in chrome}
            server = psutil.Process(srv.proc.pid)
            served = [server, *server.children(recursive=True)]
            c0, s0, t0 = _cpu_s(chrome), _cpu_s(served), time.monotonic()
            time.sleep(seconds)
            c1, s1, t1 = _cpu_s(chrome), _cpu_s(served), time.monotonic()
            browser.close()
    finally:
        srv.stop()
    share: dict[str, float] = {}
    for p in chrome:
        if p.pid in c0 and p.pid in c1:
            k = f"chromium_{kinds[p.pid]}"
            share[k] = share.get(k, 0.0) + (c1[p.pid] - c0[p.pid]) / (t1 - t0)
    share["chromium"] = sum(share.values())
    share["server_and_control"] = sum(s1[k] - s0[k] for k in s1 if k in s0) / (t1 - t0)
    return {k: round(v, 3) for k, v in share.items()}


if __name__ == "__main__":
    view = sys.argv[1] if len(sys.argv) > 1 else "off"
    secs = float(sys.argv[2]) if len(sys.argv) > 2 else 10.0
    got = {"view": view, "seconds": secs, "cores": measure(view, secs)}
    sys.stdout.write(json.dumps(got) + "\n")
