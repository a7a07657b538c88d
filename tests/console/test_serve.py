"""`trep serve` as a real process: the loop keeps its rate while the server is busy,
a killed control process is detected and restarted, a killed server stops the arms."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time

import pytest
from websockets.sync.client import connect

from tests.conftest import report
from tests.serve_util import ServerProcess, drive


@pytest.fixture
def server(tmp_path):
    srv = ServerProcess(tmp_path / "serve.log")
    srv.wait_healthy()
    yield srv
    srv.stop()


@pytest.mark.wallclock("a rate measured over wall-clock seconds (loop_hz, telemetry_hz)")
def test_loop_keeps_its_rate_while_the_server_is_busy(server):
    time.sleep(2.2)
    before = server.get("/api/state")["status"]
    stop = threading.Event()
    count = [0]

    def hammer() -> None:
        while not stop.is_set():
            server.get("/api/state")
            server.get("/api/modes")
            count[0] += 2

    threads = [threading.Thread(target=hammer) for _ in range(6)]
    for t in threads:
        t.start()
    t0 = time.monotonic()
    time.sleep(4.0)
    # (a loaded machine answers fewer: the flood goes on until it has made 500)
    while count[0] <= 500 and time.monotonic() - t0 < 20.0:
        time.sleep(0.1)
    during = server.get("/api/state")["status"]
    stop.set()
    for t in threads:
        t.join()
    ticks = during["loop_tick"] - before["loop_tick"]
    overruns = during["overruns"] - before["overruns"]
    report(
        "loop-under-load",
        {
            "requests": count[0],
            "loop_hz": during["loop_hz"],
            "overrun_ratio": overruns / ticks,
            "tick_p99_us": during["tick_p99_us"],
        },
    )
    assert count[0] > 500  # the server really was busy
    assert during["loop_hz"] == pytest.approx(1000.0, abs=5.0)
    # The rate is what this test holds (late ticks are caught up).  How many ticks run
    # late is a timing figure: `trep bench` measures it against SPEC §9; here it only
    # guards against a collapse.  (Measured: under this ~700 requests/s flood the rare
    # overruns are wake-ups ~1 ms late while ticks take 65-170 µs; on this shared VM
    # CPU steal pushes the ratio from 0 up to ~0.1 at times.)
    assert overruns / ticks <= 0.25


@pytest.mark.wallclock("process start/kill/restart detection within wall-clock timeouts")
def test_killed_control_process_is_detected_and_restarted(server):
    pid = server.get("/api/health")["control"]["pid"]
    os.kill(pid, signal.SIGKILL)
    time.sleep(0.6)
    h = server.get("/api/health")
    assert h["status"] == "degraded" and not h["control"]["running"]
    assert not h["control"]["process_alive"]
    r = server.post("/api/control/restart")
    assert r["pid"] != pid
    h = server.get("/api/health")
    assert h["status"] == "ok" and h["control"]["pid"] == r["pid"]


@pytest.mark.wallclock("process start/kill/restart detection within wall-clock timeouts")
def test_a_restart_right_after_a_kill_waits_for_the_new_process(server):
    # Within half a second of the kill the old process's heartbeat still looks fresh:
    # the restart must not take it for the new one's (it once did, and /api/state
    # then served the dead process's last state as current).
    pid = server.get("/api/health")["control"]["pid"]
    os.kill(pid, signal.SIGKILL)
    time.sleep(0.05)
    r = server.post("/api/control/restart")
    st = server.get("/api/state")["status"]
    assert int(st["pid"]) == r["pid"] != pid
    assert st["running"] is True


@pytest.mark.wallclock("a stall of the server and a loaded machine, timed in wall-clock seconds")
def test_a_slow_server_under_load_is_not_taken_for_a_dead_one(server):
    """The server stalled outright (SIGSTOP, 2.5 s: past the loop's 1 s heartbeat
    timeout) on a machine loaded with busy processes: the loop stops the arms and
    waits; the server comes back to the same control process, which drives again."""
    pid = server.get("/api/health")["control"]["pid"]
    hogs = [subprocess.Popen([sys.executable, "-c", "import time\nt = time.monotonic() + 8\n"
                              "while time.monotonic() < t: pass"]) for _ in range(4)]  # fmt: skip
    try:
        with connect(f"ws://127.0.0.1:{server.port}/ws", open_timeout=10) as ws:
            ws.recv()
            seq = drive(ws.send, 1, 0.3)
            seq = drive(ws.send, seq, 1.5, (0.0, -0.8, 0.0, 0.0), deadman=True)
            os.kill(server.proc.pid, signal.SIGSTOP)
            time.sleep(2.5)
            os.kill(server.proc.pid, signal.SIGCONT)
            t0 = time.monotonic()
            while not server.get("/api/health")["control"]["running"]:
                assert time.monotonic() - t0 < 5.0, "the control process did not come back"
                time.sleep(0.05)
            st = server.get("/api/state")
            assert st["status"]["server_stalls"] >= 1
            # The stick still held after the stall moves nothing.  (Which guard holds it
            # depends on the order the server wakes in: the loop's, disarmed by the
            # stall, or the lease's, lapsed after 2.5 s of silence and taken back with
            # the deadman held; either way the deadman must be let go once.)
            seq = drive(ws.send, seq, 0.5, (0.0, -0.8, 0.0, 0.0), deadman=True)
            st = server.get("/api/state")
            assert [st[f"dq_cmd_{j}"] for j in ("u1", "u2", "l1", "l2")] == [0.0] * 4
            seq = drive(ws.send, seq, 0.3)  # the deadman let go once, then driven again
            drive(ws.send, seq, 1.0, (0.0, -0.8, 0.0, 0.0), deadman=True)
            st = server.get("/api/state")
            assert abs(st["dq_cmd_u2"]) > 0.05, st
    finally:
        for h in hogs:
            h.kill()
            h.wait()
    health = server.get("/api/health")["control"]
    assert health["pid"] == pid and health["starts"] == 1  # never stopped, never restarted
    report("slow-server", {"server_stalls": st["status"]["server_stalls"]})


@pytest.mark.wallclock("process start/kill/restart detection within wall-clock timeouts")
def test_killed_server_stops_the_arms_and_the_loop_exits(tmp_path):
    srv = ServerProcess(tmp_path / "serve.log")
    try:
        srv.wait_healthy()
        pid = srv.get("/api/health")["control"]["pid"]
        os.kill(srv.proc.pid, signal.SIGKILL)  # the server only: the loop is orphaned
        t0 = time.monotonic()
        srv.proc.wait(5)
        line = "stopped (server lost): arms commanded to zero"
        while line not in srv.log():
            assert time.monotonic() - t0 < 2.0, "the loop did not stop its arms within 2 s"
            time.sleep(0.02)
        while not _gone(pid):
            assert time.monotonic() - t0 < 10.0, "the control process did not exit"
            time.sleep(0.05)
    finally:
        srv.stop()


def _gone(pid: int) -> bool:
    """Exited: no such process, or a zombie that init has not reaped yet."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] == "Z"
    except FileNotFoundError:
        return True


@pytest.mark.wallclock("process start/kill/restart detection within wall-clock timeouts")
def test_sigterm_shuts_both_down_cleanly(tmp_path):
    srv = ServerProcess(tmp_path / "serve.log")
    srv.wait_healthy()
    pid = srv.get("/api/health")["control"]["pid"]
    os.kill(srv.proc.pid, signal.SIGTERM)
    # uvicorn shuts down, then re-raises the signal so a parent sees it: 0 or -15
    assert srv.proc.wait(15) in (0, -signal.SIGTERM)
    assert _gone(pid)
    log = srv.log()
    assert "stopped (stop requested): arms commanded to zero" in log
    assert "Application shutdown complete" in log


def test_non_loopback_host_without_token_is_refused_at_start():
    proc = subprocess.run(
        [sys.executable, "-m", "server.cli", "serve", "--host", "0.0.0.0"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2
    assert "token is required" in proc.stderr and "--token or TREP_TOKEN" in proc.stderr
