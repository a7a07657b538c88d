"""Fault sweep (SPEC §5, §10): while a page drives, each fault stops the arms and the
console says what happened.  The silent hardware box is swept in
test_hardware_console.py (it needs the emulator rig)."""

from __future__ import annotations

import os
import signal
import time
import urllib.error

import pytest

from tests.browser.conftest import Console, moving, open_page, reset_home, stopped
from tests.conftest import report
from tests.serve_util import ServerProcess

PULL = (0.0, 0.8, 0.0, 0.0)
DEADMAN = 4
FIGURES: dict[str, float] = {}


def _drive(c: Console) -> None:
    c.let_go()
    c.pad(PULL, [DEADMAN])
    c.wait_state(moving, timeout=5.0)


def _alert(c: Console, text: str, timeout_ms: int = 5000) -> None:
    c.page.wait_for_function(
        "t => document.getElementById('alerts').textContent.includes(t)", arg=text,
        timeout=timeout_ms,
    )  # fmt: skip


def _page_fault_unplug(c: Console) -> str:
    c.page.evaluate("window.__unplug()")
    return "No gamepad"


def _page_fault_silent_socket(c: Console) -> str:
    # Half-open: the socket stays up (telemetry still arrives) but nothing gets through.
    c.page.evaluate("WebSocket.prototype.send = function () {}")
    return "no fresh input"


def _page_fault_dropped_socket(c: Console) -> str:
    # The connection drops and cannot come back (the network is gone).
    c.page.evaluate(
        "window.WebSocket = function () { throw new Error('network down'); };"
        "window.trep.ws.close();"
    )
    return "disconnected"


@pytest.mark.wallclock("a real browser on a shared VM: a 100 ms stall makes input stale")
@pytest.mark.parametrize(
    ("inject", "where"),
    [
        (_page_fault_unplug, "#pad-status"),
        (_page_fault_silent_socket, "#alerts"),
        (_page_fault_dropped_socket, "#conn-text"),
    ],
    ids=["pad-unplugged", "socket-silent", "socket-dropped"],
)
def test_a_page_side_fault_stops_the_arm_and_is_shown(browser, server, inject, where):
    reset_home(server)
    c = open_page(browser, server)
    try:
        _drive(c)
        t0 = time.monotonic()
        text = inject(c)
        c.wait_state(stopped, timeout=1.0)
        FIGURES[inject.__name__] = time.monotonic() - t0
        c.page.wait_for_function(
            "([sel, t]) => document.querySelector(sel).textContent.includes(t)",
            arg=[where, text],
            timeout=5000,
        )
        assert c.errors() == [] or inject is _page_fault_dropped_socket, c.errors()
        time.sleep(0.3)
        assert stopped(c.state())  # and it stays stopped
    finally:
        c.page.context.close()
        time.sleep(0.2)


@pytest.mark.wallclock("a real browser on a shared VM: a 100 ms stall makes input stale")
def test_a_killed_control_process_stops_the_arm_is_shown_and_restarts_safely(browser, server):
    reset_home(server)
    c = open_page(browser, server)
    try:
        _drive(c)
        pid = server.get("/api/health")["control"]["pid"]
        os.kill(pid, signal.SIGKILL)  # the sim plant dies with it: nothing drives the arm
        c.page.wait_for_function(
            "document.getElementById('loop-text').textContent.includes('CONTROL PROCESS DOWN')",
            timeout=5000,
        )
        _alert(c, "control process down: press Restart")
        assert server.get("/api/health")["status"] == "degraded"
        c.page.click("#restart")  # the operator restarts it from the page
        t_end = time.monotonic() + 30
        while server.get("/api/health")["control"]["pid"] in (pid, None):
            assert time.monotonic() < t_end, "the control process was not restarted"
            time.sleep(0.2)
        server.wait_healthy()
        # The deadman is still held on the pad: the new loop must not move until it
        # has been let go once.
        time.sleep(0.5)
        assert stopped(c.state())
        _drive(c)  # and then it drives again
    finally:
        c.page.context.close()
        time.sleep(0.2)


@pytest.mark.wallclock("a real browser on a shared VM: a 100 ms stall makes input stale")
def test_a_killed_server_stops_the_arms_and_the_page_says_so(browser, tmp_path):
    srv = ServerProcess(tmp_path / "serve.log", 300)
    try:
        srv.wait_healthy()
        c = open_page(browser, srv)
        _drive(c)
        os.kill(srv.proc.pid, signal.SIGKILL)  # the server only: the loop is orphaned
        t0 = time.monotonic()
        line = "stopped (server lost): arms commanded to zero"
        while line not in srv.log():
            assert time.monotonic() - t0 < 2.0, "the loop did not stop its arms within 2 s"
            time.sleep(0.02)
        FIGURES["server_killed_to_zero_s"] = time.monotonic() - t0
        c.page.wait_for_function(
            "document.getElementById('conn-text').textContent.includes('disconnected')",
            timeout=5000,
        )
        with pytest.raises(urllib.error.URLError):
            srv.get("/api/health", timeout=1.0)
        c.page.context.close()
    finally:
        srv.stop()
        report("fault_sweep", FIGURES)
