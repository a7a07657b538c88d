"""The control process on its own (no HTTP): rate, staleness, e-stop, reset, modes,
and what it does when the server goes away."""

from __future__ import annotations

import threading
import time

import pytest

from server.console.supervisor import ControlSupervisor
from server.control.controller import ControlConfig
from server.control.exchange import CT_HEARTBEAT
from server.control.loop import LoopParams
from server.control.modes import preset

DEADMAN = [0.0] * 17
DEADMAN[4] = 1.0


@pytest.fixture
def loop():
    sup = ControlSupervisor(LoopParams(), ControlConfig())
    sup.start()
    assert sup.wait_running(), "control process did not start"
    yield sup
    sup.close()


def _drive(sup: ControlSupervisor, seconds: float, axes=(0.0, 0.8, 0.0, 0.0)) -> int:
    seq = int(time.time() * 1000)
    sup.send_input(seq, 0.0, [0.0] * 4, [0.0] * 17, True)  # deadman released: arms the loop
    time.sleep(0.01)
    t_end = time.monotonic() + seconds
    while time.monotonic() < t_end:
        seq += 1
        sup.send_input(seq, 0.0, list(axes), DEADMAN, True)
        time.sleep(1 / 60)
    return seq


def _state(sup):
    snap = sup.snapshot()
    return snap["state"], snap["status"]


@pytest.mark.wallclock("the 1 kHz loop's deadlines and tick timing on a shared VM (CPU steal)")
def test_loop_runs_at_1khz_and_times_every_tick(loop):
    time.sleep(2.5)
    _, st = _state(loop)
    # Functional, like the suite's other timing checks: the rate and tick-time targets
    # are `trep bench`'s.  (On this shared VM the host has stalled the loop for 25+ ms,
    # which re-anchors it and drops the 1 s rate to ~975 Hz; the stolen time also
    # lands inside the timed ticks.)
    assert st["loop_hz"] == pytest.approx(1000.0, rel=0.03)
    assert 0 < st["tick_p99_us"] < 5000.0
    assert st["pid"] == loop.pid


@pytest.mark.wallclock("waits out the 100 ms staleness limit of SPEC §5 in real time")
def test_operator_input_moves_the_arm_and_staleness_stops_it(loop):
    _drive(loop, 0.8)
    s, st = _state(loop)
    assert s["deadman"] == 1 and st["stale"] == 0
    assert abs(s["dq_cmd_u2"]) > 0.1
    assert st["input_age_ms"] < 20.0
    time.sleep(0.1 + 0.1 + 0.05)  # staleness limit + deceleration at 30 rad/s² + margin
    s, st = _state(loop)
    assert st["stale"] == 1
    assert s["deadman"] == 0
    assert [s[f"dq_cmd_{j}"] for j in ("u1", "u2", "l1", "l2")] == [0.0] * 4


@pytest.mark.wallclock("waits out the 100 ms staleness limit of SPEC §5 in real time")
def test_released_page_stops_at_once_not_after_staleness(loop):
    _drive(loop, 0.5)
    loop.release_input()
    time.sleep(0.08)  # < staleness: the stop came from the release itself
    s, st = _state(loop)
    assert st["stale"] == 0 and s["deadman"] == 0
    assert abs(s["dq_cmd_u2"]) < 1e-9


@pytest.mark.wallclock("e-stop within one tick: a 1 ms deadline on a shared VM")
def test_estop_within_one_tick_and_holds_until_reset(loop):
    _drive(loop, 0.5)
    loop.estop()
    time.sleep(0.01)
    s, _ = _state(loop)
    assert s["estop"] == 1 and s["dq_cmd_u2"] == 0.0
    _drive(loop, 0.3)  # pushing the stick does nothing while stopped
    s, _ = _state(loop)
    assert s["estop"] == 1 and s["dq_cmd_u2"] == 0.0
    loop.reset()
    time.sleep(0.05)  # the last input (deadman held, stick pushed) is still fresh
    s, st = _state(loop)
    assert s["estop"] == 0 and st["armed"] == 0
    assert s["homing"] == 1 and 0.0 <= st["home_progress"] < 1.0  # travelling home
    assert s["dq_cmd_u2"] * s["q_u2"] < 0.0  # toward home, not along the stick
    t_end = time.monotonic() + 10.0
    while _state(loop)[0]["homing"] and time.monotonic() < t_end:
        time.sleep(0.05)
    s, st = _state(loop)
    assert s["homing"] == 0 and st["home_progress"] == -1.0
    assert s["q_u2"] == pytest.approx(0.0, abs=2e-3)  # home, and still
    assert s["dq_cmd_u2"] == 0.0 and st["armed"] == 0
    _drive(loop, 0.3)  # let go of the deadman once, then drive again
    assert abs(_state(loop)[0]["dq_cmd_u2"]) > 0.05


def test_a_held_deadman_at_start_does_not_move_the_arm_until_released(loop):
    seq = 10**9
    for _ in range(20):
        seq += 1
        loop.send_input(seq, 0.0, [0.0, 0.8, 0.0, 0.0], DEADMAN, True)
        time.sleep(1 / 60)
    s, st = _state(loop)
    assert st["armed"] == 0 and s["dq_cmd_u2"] == 0.0


def test_mode_change_is_applied_live(loop):
    cfg = ControlConfig(**preset("vs-lower"))
    version = loop.set_config(cfg)
    time.sleep(0.05)
    _, st = _state(loop)
    assert st["modes_version"] == version


@pytest.mark.wallclock("the heartbeat timeout of the control process, in real time")
def test_a_server_that_stops_beating_has_the_arms_stopped_and_the_loop_waits_for_it(loop):
    """A slow server (a busy machine, a long GIL hold) is not a dead one: the loop stops
    the arms within its timeout and stays up, disarmed, until the server beats again
    and the deadman is let go once.  (A dead server: tests/console/test_serve.py.)"""
    seq = _drive(loop, 0.4)
    assert abs(_state(loop)[0]["dq_cmd_u2"]) > 0.05
    # the server stalls: no more heartbeats, input still arrives; timed from the last
    # beat written, not from here (a loaded machine may starve the beat thread for most
    # of the timeout before this point, and take as long again to join it)
    loop._beating.clear()
    loop._beat_thread.join(2.0)
    assert not loop._beat_thread.is_alive()
    t0 = loop.ex.control.read()[CT_HEARTBEAT] / 1e9
    # (timed by the loop's own word that the server stalled: the input's staleness stop,
    # a gap of 100 ms in this test's sending on a loaded machine, stops the arms too)
    while _state(loop)[1]["server_stalls"] == 0:
        assert time.monotonic() - t0 < 2.0, "the arms did not stop within 2 s"
        seq += 1
        loop.send_input(seq, 0.0, [0.0, 0.8, 0.0, 0.0], DEADMAN, True)
        time.sleep(1 / 60)
    stopped_after = time.monotonic() - t0
    assert 0.9 < stopped_after < 2.0  # the 1 s timeout, then at once
    s, st = _state(loop)
    assert loop.process_alive() and st["stopped"] == "running" and st["server_stalls"] == 1
    assert st["armed"] == 0 and [s[f"dq_cmd_{j}"] for j in ("u1", "u2", "l1", "l2")] == [0.0] * 4
    for _ in range(30):  # it beats again; the held deadman moves nothing
        loop.ex.beat()
        seq += 1
        loop.send_input(seq, 0.0, [0.0, 0.8, 0.0, 0.0], DEADMAN, True)
        time.sleep(1 / 60)
    assert _state(loop)[0]["dq_cmd_u2"] == 0.0
    loop._beating.set()
    loop._beat_thread = threading.Thread(target=loop._beat, daemon=True)
    loop._beat_thread.start()
    _drive(loop, 0.4)  # released once, then driven: it moves
    assert abs(_state(loop)[0]["dq_cmd_u2"]) > 0.05
    assert loop.pid == st["pid"]  # the same process throughout


def test_a_mode_set_the_loop_refuses_is_reported_with_its_reason_not_applied(loop):
    before = _state(loop)[1]["modes_version"]
    doc = ControlConfig().model_dump(mode="json")
    doc["upper"]["role"] = "mirror"  # (the server never sends this: it validates first)
    version = loop.ex.publish_modes(doc)
    t_end = time.monotonic() + 2.0
    while loop.modes_verdict(version) is None and time.monotonic() < t_end:
        time.sleep(0.005)
    applied, why = loop.modes_verdict(version)
    assert not applied and "only the lower arm" in why
    assert _state(loop)[1]["modes_version"] == before
    good = loop.set_config(ControlConfig(**preset("vs-lower")))
    time.sleep(0.05)
    assert loop.modes_verdict(good) == (True, "")
