"""The suite's machine lock: a rerun waits for the other worker's test and then has
the machine to itself; the other worker's next test waits for it."""

from __future__ import annotations

import subprocess
import sys
import threading
import time

from tests.machine_lock import MachineLock

HOLD = """
import sys
from pathlib import Path
from tests.machine_lock import MachineLock
m = MachineLock(Path(sys.argv[1]))
m.take(exclusive=False)
print("held", flush=True)
sys.stdin.readline()
m.release()
print("released", flush=True)
sys.stdin.readline()
"""


def _other_worker(folder) -> subprocess.Popen:
    p = subprocess.Popen([sys.executable, "-c", HOLD, str(folder)], text=True,
                         stdin=subprocess.PIPE, stdout=subprocess.PIPE)  # fmt: skip
    assert p.stdout is not None and p.stdout.readline() == "held\n"
    return p


def _taken_in_thread(lock: MachineLock, exclusive: bool) -> threading.Event:
    got = threading.Event()

    def take() -> None:
        lock.take(exclusive)
        got.set()

    threading.Thread(target=take, daemon=True).start()
    return got


def test_a_rerun_waits_for_the_other_workers_test_and_then_holds_the_machine(tmp_path):
    other = _other_worker(tmp_path)  # the other worker's test, running
    try:
        mine = MachineLock(tmp_path)
        got = _taken_in_thread(mine, exclusive=True)
        assert not got.wait(0.3)  # a rerun waits for it...
        other.stdin.write("\n")
        other.stdin.flush()
        assert other.stdout.readline() == "released\n"
        assert got.wait(5.0)  # ...and runs once it has ended
        late = _taken_in_thread(MachineLock(tmp_path), False)  # a test wanting to start
        assert not late.wait(0.3)  # waits while the rerun runs
        mine.release()
        assert late.wait(5.0)
    finally:
        other.kill()
        other.wait()


def test_tests_run_beside_each_other_and_letting_go_frees_a_waiting_rerun(tmp_path):
    other = _other_worker(tmp_path)
    try:
        a = MachineLock(tmp_path)
        t0 = time.monotonic()
        a.take(exclusive=False)  # two first attempts at once: no wait
        assert time.monotonic() - t0 < 2.0
        r = MachineLock(tmp_path)
        rerun = _taken_in_thread(r, exclusive=True)
        other.stdin.write("\n")  # the other worker's test ends; this one still runs:
        other.stdin.flush()
        assert not rerun.wait(0.3)  # the rerun waits for it
        with a.let_go():  # it waits for something else (the browser modules' turn)...
            assert rerun.wait(5.0)  # ...so the rerun runs
            r.release()
        assert a.mode is not None  # and it holds the machine again after
        a.release()
    finally:
        other.kill()
        other.wait()


def test_an_alone_test_shares_the_machine_once_its_timed_part_is_over(tmp_path):
    alone = MachineLock(tmp_path)
    alone.take(exclusive=True)
    waiting = _taken_in_thread(MachineLock(tmp_path), False)  # the other worker's next test
    assert not waiting.wait(0.3)  # waits while the timed part runs
    alone.share()
    assert waiting.wait(5.0)  # and starts beside what is left of it
    assert alone.mode is not None
    alone.release()
