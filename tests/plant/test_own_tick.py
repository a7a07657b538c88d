"""Which status a host tick takes (HardwarePlant._own): the newest on a tick that came on
time; after a stall of the host, the late tick and the quick ones catching up take the
burst's statuses one by one, each naming the command the box really held, so that a
recording's rows stay one box tick apart (what identification rolls out)."""

from __future__ import annotations

import math
import time
from pathlib import Path
from types import SimpleNamespace

import pytest

from server.plant import hardware
from server.plant.calibration import load_calibration
from server.plant.hardware import MAX_BEHIND, HardwareConfig, HardwarePlant
from server.plant.protocol import ST_ENABLED, ST_WATCHDOG, Status

VM_CAL = load_calibration(Path(__file__).with_name("shared_vm_calibration.toml"))
DT = 0.001


class Host:
    """A HardwarePlant with no socket and a clock of its own: each tick is handed what
    arrived, and when it polls relative to the last tick (on time, late, or catching
    up), whatever the machine's load."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch) -> None:
        self.now = time.monotonic()
        clock = SimpleNamespace(monotonic=lambda: self.now, monotonic_ns=time.monotonic_ns)
        monkeypatch.setattr(hardware, "time", clock)
        self.p = HardwarePlant(HardwareConfig(io="127.0.0.1:5005"), VM_CAL)
        self.p._cal[:] = VM_CAL.flat()
        self.arrived: list[Status] = []
        self.p._recv_all = lambda: [(st, None) for st in self._drain()]  # type: ignore[method-assign]
        self.taken: list[int | None] = []
        self.said: list[float] = []

    def _drain(self) -> list[Status]:
        out, self.arrived = self.arrived, []
        return out

    def tick(self, gap: float, *statuses: Status) -> None:
        """One host tick `gap` s after the last, `statuses` arrived since; the command it
        sends is seq + 1 (as _send counts)."""
        self.arrived = list(statuses)
        self.now += gap
        before = self.p._last
        self.p.prepare()
        self.taken.append(self.p._last.seq if self.p._last is not before else None)
        self.said.append(self.p.io_cmd_lag)
        self.p._seq += 1


def _st(seq: int, cmd_seq: int, flags: int = ST_ENABLED) -> Status:
    return Status(seq, cmd_seq, seq * 1000, (0, 0, 0, 0), 0, flags)


def _steady(h: Host, ticks: int, s0: int = 100) -> int:
    """On-time ticks, one status each naming the command sent the tick before."""
    for k in range(ticks):
        h.tick(DT, _st(s0 + k, h.p._seq))
    return s0 + ticks


def test_after_a_stall_of_the_host_each_catch_up_tick_takes_its_own_status(monkeypatch):
    h = Host(monkeypatch)
    s = _steady(h, 5)
    held = h.p._seq  # the command the box held through the stall
    burst = [_st(s + k, held) for k in range(5)]  # the box's ticks while the host stood
    h.tick(5 * DT, *burst)  # the late tick
    for _ in range(4):
        h.tick(0.1 * DT)  # the quick ones that catch up
    h.tick(DT, _st(s + 5, h.p._seq))  # on time again: the newest command drove this one
    assert h.taken[5:] == [s, s + 1, s + 2, s + 3, s + 4, s + 5]
    # the step from each: driven by the command the box held (1..5 rows back), then by
    # the newest of the burst the host sent while catching up
    assert h.said[5:] == [1.0, 2.0, 3.0, 4.0, 5.0, 1.0]
    assert all(x == 1.0 for x in h.said[1:5])


def test_on_time_ticks_take_the_newest_so_no_queue_stands(monkeypatch):
    h = Host(monkeypatch)
    s = _steady(h, 3)
    # two came by an on-time tick (one a little late, one early): the newest is taken
    h.tick(DT, _st(s, h.p._seq - 1), _st(s + 1, h.p._seq))
    h.tick(DT, _st(s + 2, h.p._seq))
    assert h.taken[3:] == [s + 1, s + 2] and h.p._ahead == []
    assert h.said[3:] == [1.0, 1.0]


def test_a_lost_status_is_a_held_tick_and_the_next_takes_its_own(monkeypatch):
    h = Host(monkeypatch)
    s = _steady(h, 3)
    h.tick(DT)  # status s lost
    h.tick(DT, _st(s + 1, h.p._seq))
    assert h.taken[3:] == [None, s + 1]
    assert math.isnan(h.said[3]) and h.said[4] == 1.0


def test_a_lost_status_in_a_burst_is_held_and_the_rest_wait_for_their_ticks(monkeypatch):
    h = Host(monkeypatch)
    s = _steady(h, 3)
    held = h.p._seq
    h.tick(4 * DT, _st(s, held), _st(s + 2, held), _st(s + 3, held))  # s + 1 lost
    for _ in range(3):
        h.tick(0.1 * DT)
    assert h.taken[3:] == [s, None, s + 2, s + 3]
    assert h.said[3] == 1.0 and math.isnan(h.said[4]) and h.said[5:] == [3.0, 4.0]


def test_a_watchdog_in_a_status_still_waiting_stops_the_arms_at_once(monkeypatch):
    h = Host(monkeypatch)
    s = _steady(h, 3)
    held = h.p._seq
    h.p._clear_until = 0.0
    h.tick(3 * DT, _st(s, held), _st(s + 1, held), _st(s + 2, held, ST_WATCHDOG))
    assert h.taken[3] == s and h.p.fault != 0


@pytest.mark.parametrize("behind", [MAX_BEHIND + 1, 3 * MAX_BEHIND])
def test_a_host_far_behind_re_locks_to_the_newest(monkeypatch, behind):
    h = Host(monkeypatch)
    s = _steady(h, 3)
    h.tick(behind * DT, *[_st(s + k, h.p._seq) for k in range(behind)])
    h.tick(0.1 * DT)
    assert h.taken[3:] == [s + behind - 1, None] and h.p._ahead == []


def test_statuses_running_behind_the_host_re_lock_it(monkeypatch):
    """Every status comes a tick after the host looked for it (a delay came on the
    link): late, they are still taken, not dropped as passed."""
    h = Host(monkeypatch)
    s = _steady(h, 3)
    h.tick(DT)  # s not yet here
    h.tick(1.6 * DT, _st(s, h.p._seq - 1))  # a late tick: s's own tick has passed
    h.tick(0.4 * DT, _st(s + 1, h.p._seq - 1))
    h.tick(DT, _st(s + 2, h.p._seq - 1))
    assert h.taken[3:] == [None, s, s + 1, s + 2]
    assert h.said[4:] == [2.0, 2.0, 2.0]
