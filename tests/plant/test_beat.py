"""The host's beat locked to the I/O box's (plant/beat.py): from any phase, the host's
ticks settle BEAT_AFTER_NS after the box's status arrives, so every command reaches the
box in time for the same box tick, and identification's one command lag holds."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from server.plant.beat import BEAT_AFTER_NS, MAX_STEP_NS, beat_error_ns, correction_ns
from server.plant.hardware import HardwareConfig, HardwarePlant
from tests.plant.test_hardware import VM_CAL
from tests.plant.test_hardware_e2e import VM_CAL as VM_CAL_PATH
from tests.plant.test_hardware_e2e import Emulator

PERIOD = 1_000_000


def test_the_correction_takes_a_share_of_the_error_out_and_never_more_than_a_step():
    assert beat_error_ns(5_000_000, None) == 0  # no stamp: the beat is held
    assert beat_error_ns(5_000_000, 5_000_000 - BEAT_AFTER_NS - 100_000) == 100_000
    assert correction_ns(0) == 0
    assert correction_ns(100_000) == -5_000  # late: the next tick comes sooner
    assert correction_ns(-100_000) == 5_000
    assert correction_ns(10_000_000) == -MAX_STEP_NS
    assert correction_ns(-10_000_000) == MAX_STEP_NS


def _drive(tmp: Path, locked: bool, seconds: float = 3.0) -> tuple[list[int], list[int]]:
    """A 1 kHz host beat (spinning to deadlines, as the loop does) against the emulated
    box, started where a command just misses the box's next tick: 950 µs after a
    status arrived (measured here: unlocked, 2 in flight on 99.5 % of the ticks; locked,
    1 on every tick, the phase within 17-22 µs of its target at p90).  Returns each
    tick's phase error and the commands in flight (the host's newest sequence number
    less the one the box reports applied)."""
    # (a box of its own process, as a real one is: in this one it would wait for the GIL)
    box = Emulator(tmp / f"emulator-{locked}.log", "--calibration", str(VM_CAL_PATH))
    plant = HardwarePlant(HardwareConfig(io=f"127.0.0.1:{box.port}"), VM_CAL)
    plant.configure()
    plant.activate()
    errors, in_flight = [], []
    try:
        while plant._arrival_ns is None:  # a stamped status first
            plant.prepare()
        deadline = plant._arrival_ns + 950_000 + 5 * PERIOD
        t_end = time.monotonic_ns() + int(seconds * 1e9)
        while deadline < t_end:
            while time.monotonic_ns() < deadline:
                pass
            t_start = time.monotonic_ns()
            plant.prepare()
            plant.finish()  # the command (zero codes) with its sequence number
            err = plant.beat_error_ns(t_start)
            errors.append(err)
            in_flight.append((plant._seq - plant._last.cmd_seq) & 0xFFFFFFFF)
            deadline += PERIOD + (correction_ns(err) if locked else 0)
    finally:
        plant.close()
        box.stop()
    return errors, in_flight


@pytest.mark.wallclock("a 1 kHz host beat against the emulated box's, over loopback")
# (the unlocked half needs the box's clock where it started: beside a CPU hog the box
# re-anchors after a stall, its phase moves, and the unlocked commands lagged one tick on
# 99.6 % of ticks, as the locked ones did; the locked half held there too, p90 22 µs)
@pytest.mark.alone
def test_the_host_locks_onto_the_box_and_its_commands_lag_one_tick_every_tick(tmp_path):
    errors, in_flight = _drive(tmp_path, locked=True)
    settled = slice(500, None)  # (half a second to lock from the worst phase)
    err = np.abs(np.array(errors[settled]))
    assert np.percentile(err, 90) < 150_000, np.percentile(err, [50, 90, 99])
    # one value of the lag in 99 % of the ticks: the command sent a tick ago applied
    values, counts = np.unique(in_flight[settled], return_counts=True)
    assert counts.max() >= 0.99 * counts.sum(), dict(zip(values, counts, strict=True))
    assert values[counts.argmax()] == 1
    # unlocked, the phase it started at decides: there, most commands miss the box's
    # next tick (two in flight), or some do
    _, free = _drive(tmp_path, locked=False)
    values, counts = np.unique(free[settled], return_counts=True)
    ones = counts[values == 1].sum()
    assert ones < 0.99 * counts.sum(), dict(zip(values, counts, strict=True))
