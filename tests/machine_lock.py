"""The machine, shared between the suite's workers: a test runs beside another, but
the rerun of a wall-clock test runs alone.

A wall-clock test that failed beside the other worker's load fails again beside it
when rerun at once (on a host 3x slower than usual, every rerun of four tests did).
So each attempt holds this lock for its setup, call and teardown: a first attempt
shared, a rerun exclusive (the other worker finishes its test and waits).  A gate
taken before the lock keeps a waiting rerun from being starved by the other worker's
next tests.  (flock: released by the kernel if a worker dies.)"""

from __future__ import annotations

import contextlib
import fcntl
import tempfile
from collections.abc import Iterator
from pathlib import Path


class MachineLock:
    def __init__(self, folder: Path) -> None:
        self._main = (folder / "trep-tests-machine.lock").open("w")
        self._gate = (folder / "trep-tests-machine.gate").open("w")
        self.mode: int | None = None  # fcntl.LOCK_SH or LOCK_EX while held

    def take(self, exclusive: bool) -> None:
        mode = fcntl.LOCK_EX if exclusive else fcntl.LOCK_SH
        fcntl.flock(self._gate, fcntl.LOCK_EX)
        try:
            fcntl.flock(self._main, mode)
        finally:
            if not exclusive:  # (a rerun keeps the gate: no new test starts meanwhile)
                fcntl.flock(self._gate, fcntl.LOCK_UN)
        self.mode = mode

    def share(self) -> None:
        """From exclusive to shared, for the part of an `alone` test that no longer needs
        the CPU to itself (a calibration run's fit after its real-time run)."""
        if self.mode == fcntl.LOCK_EX:
            fcntl.flock(self._main, fcntl.LOCK_SH)
            fcntl.flock(self._gate, fcntl.LOCK_UN)
            self.mode = fcntl.LOCK_SH

    def release(self) -> None:
        fcntl.flock(self._main, fcntl.LOCK_UN)
        fcntl.flock(self._gate, fcntl.LOCK_UN)
        self.mode = None

    @contextlib.contextmanager
    def let_go(self) -> Iterator[None]:
        """Not held while this waits for something another worker holds (the browser
        modules' turn): a rerun there could otherwise wait for this test for ever."""
        mode = self.mode
        if mode is not None:
            self.release()
        try:
            yield
        finally:
            if mode is not None:
                self.take(mode == fcntl.LOCK_EX)


MACHINE = MachineLock(Path(tempfile.gettempdir()))


@contextlib.contextmanager
def browser_turn() -> Iterator[None]:
    """The browser modules' turn, one module at a time across the workers (taken by
    each browser module, and by a module that must not run beside one: its console
    and busy Chromium cost most of a core even between tests)."""
    with open(Path(tempfile.gettempdir()) / "trep-tests-browser.lock", "w") as lock:
        with MACHINE.let_go():
            fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)
