"""The hardware backend against the I/O-box emulator over real loopback sockets:
it drives the arm, rides through losses, faults on a silent box and recovers only
after a reset; malformed or foreign datagrams are counted and ignored."""

from __future__ import annotations

import gc
import socket
import threading
import time
from pathlib import Path

import pytest

from server.errors import PlantError
from server.plant.base import DIAG_FIELDS, FAULT_NAMES, FAULT_SILENT, fault_text
from server.plant.calibration import load_calibration
from server.plant.emulator import EmulatorConfig, IOBoxEmulator
from server.plant.hardware import HardwareConfig, HardwarePlant, parse_hostport
from server.plant.protocol import Hello

D = {name: i for i, name in enumerate(DIAG_FIELDS)}
# The emulator shares this VM with the test: link times that ride through its stalls.
VM_CAL = load_calibration(Path(__file__).with_name("shared_vm_calibration.toml"))
FAULT_S = VM_CAL.link.fault_after_ms / 1e3
WATCHDOG_S = VM_CAL.link.watchdog_ms / 1e3


@pytest.fixture
def box(request):
    loss = getattr(request, "param", 0.0)
    b = IOBoxEmulator(EmulatorConfig(listen="127.0.0.1:0", loss=loss, seed=3), VM_CAL)
    # As `trep emulator` does: no cyclic-GC pauses (tens of ms) in the box's beat.
    gc.collect()
    gc.disable()
    b.start()
    yield b
    b.stop()
    gc.enable()


def _host(box: IOBoxEmulator) -> HardwarePlant:
    """The host side, configured and active, talking to `box`."""
    host, port = box.address
    p = HardwarePlant(HardwareConfig(io=f"{host}:{port}"), VM_CAL)
    p.configure()
    p.activate()
    return p


@pytest.fixture
def plant(box):
    p = _host(box)
    yield p
    p.close()


def _run(plant: HardwarePlant, seconds: float, dq=(0.0, 0.0, 0.0, 0.0)) -> list:
    """A 1 kHz host loop (sleeping to deadlines) for a while; returns the readings."""
    out = []
    t_next = time.monotonic()
    t_end = t_next + seconds
    while t_next < t_end:
        out.append(plant.read())
        plant.write(dq)
        t_next += 0.001
        time.sleep(max(0.0, t_next - time.monotonic()))
    return out


@pytest.mark.wallclock("the UDP link timing (loss, watchdog, delay) against the emulator")
def test_handshake_and_a_command_moves_the_emulated_arm(plant, box):
    assert plant.version == 1 and plant.box_watchdog_ms == VM_CAL.link.watchdog_ms
    r0 = plant.read()
    assert r0.q == pytest.approx((1.5707963, 0.0, 1.5707963, 0.0), abs=1e-4)
    readings = _run(plant, 0.5, dq=(0.0, 0.5, 0.0, 0.0))
    moved = readings[-1].q[1] - r0.q[1]
    assert 0.15 < moved < 0.26  # 0.5 rad/s for 0.5 s, less the servo lag and latency
    assert readings[-1].dq[1] == pytest.approx(0.5, abs=0.1)  # estimated from counts
    assert abs(readings[-1].q[0] - r0.q[0]) < 1e-3  # the other joints hold
    diag = plant.diagnostics()
    assert diag[D["plant_fault"]] == 0 and diag[D["io_bad"]] == 0
    assert box.rx > 400


@pytest.mark.wallclock("the UDP link timing (loss, watchdog, delay) against the emulator")
@pytest.mark.parametrize("box", [0.10], indirect=True)
def test_ten_percent_loss_each_way_is_ridden_through(plant, box):
    readings = _run(plant, 1.5, dq=(0.0, 0.4, 0.0, 0.0))
    diag = plant.diagnostics()
    assert diag[D["plant_fault"]] == 0, FAULT_NAMES.get(diag[D["plant_fault"]])
    assert diag[D["io_lost"]] > 50  # really lost: counted from sequence gaps
    assert box.dropped > 100
    assert readings[-1].q[1] - readings[0].q[1] > 0.4


@pytest.mark.wallclock("the UDP link timing (loss, watchdog, delay) against the emulator")
def test_a_silent_box_is_a_fault_within_the_fault_time_and_needs_a_reset(plant, box):
    _run(plant, 0.2, dq=(0.0, 0.5, 0.0, 0.0))
    box.set_dead(True)
    t0 = time.monotonic()
    while not plant.diagnostics()[D["plant_fault"]]:
        _run(plant, 0.001, dq=(0.0, 0.5, 0.0, 0.0))
        assert time.monotonic() - t0 < 2.0
    took = time.monotonic() - t0
    assert plant.diagnostics()[D["plant_fault"]] == FAULT_SILENT
    assert FAULT_S * 0.9 < took < WATCHDOG_S  # the host's fault time, inside the watchdog
    box.set_dead(False)
    _run(plant, 0.3, dq=(0.0, 0.5, 0.0, 0.0))
    assert plant.diagnostics()[D["plant_fault"]] == FAULT_SILENT  # back, but still faulted
    q_before = plant.read().q[1]
    _run(plant, 0.2, dq=(0.0, 0.5, 0.0, 0.0))
    assert abs(plant.read().q[1] - q_before) < 0.01  # faulted: zero sent, nothing moves
    plant.activate()  # the operator's reset
    _run(plant, 0.3, dq=(0.0, 0.5, 0.0, 0.0))
    assert plant.diagnostics()[D["plant_fault"]] == 0
    assert plant.read().q[1] - q_before > 0.05


@pytest.mark.wallclock("the box's 300 ms watchdog counts wall-clock time from the fixture on")
def test_malformed_and_foreign_datagrams_are_counted_and_ignored(plant, box):
    port = plant.sock.getsockname()[1]
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for junk in (b"", b"\x00" * 44, b"TRPS" + b"\xff" * 40, b"x" * 200):
            s.sendto(junk, ("127.0.0.1", port))
    time.sleep(0.01)
    readings = _run(plant, 0.1)
    assert plant.diagnostics()[D["io_bad"]] == 4
    assert plant.diagnostics()[D["plant_fault"]] == 0
    assert all(abs(r.q[1]) < 1e-3 for r in readings)
    assert box.bad == 0


def test_the_box_counts_junk_too(box):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.sendto(b"garbage", box.address)
        s.sendto(b"TRPC" + b"\0" * 24, box.address)  # a command from a stranger
    time.sleep(0.05)
    assert box.bad == 2


def _short_timeout():
    cal = load_calibration()
    return cal.model_copy(update={"link": cal.link.model_copy(update={"connect_timeout_s": 0.3})})


def test_no_box_fails_at_start_saying_what_to_do():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as silent:
        silent.bind(("127.0.0.1", 0))
        p = HardwarePlant(
            HardwareConfig(io=f"127.0.0.1:{silent.getsockname()[1]}"), _short_timeout()
        )
        with pytest.raises(PlantError, match=r"no I/O box answers .*trep emulator"):
            p.configure()
        p.close()


def test_a_box_without_a_common_version_fails_at_start_naming_both():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as old_box:
        old_box.bind(("127.0.0.1", 0))
        old_box.settimeout(2.0)

        def answer():  # a box that speaks only version 7
            _data, addr = old_box.recvfrom(64)
            old_box.sendto(Hello(0, 7, 7, 50).pack(), addr)

        t = threading.Thread(target=answer)
        t.start()
        p = HardwarePlant(
            HardwareConfig(io=f"127.0.0.1:{old_box.getsockname()[1]}"), _short_timeout()
        )
        with pytest.raises(
            PlantError, match=r"speaks protocol versions 7\.\.7, this console \(1,\)"
        ):
            p.configure()
        t.join()
        p.close()


@pytest.mark.parametrize(
    ("text", "pattern"),
    [("localhost", "not HOST:PORT"), ("h:x", "not a number"), ("h:70000", "outside")],
)
def test_io_address_is_checked(text, pattern):
    with pytest.raises(ValueError, match=pattern):
        parse_hostport(text)


def _box(**kw) -> IOBoxEmulator:
    b = IOBoxEmulator(EmulatorConfig(listen="127.0.0.1:0", **kw), VM_CAL)
    b.start()
    return b


@pytest.mark.wallclock("the UDP link timing (loss, watchdog, delay) against the emulator")
def test_the_delay_option_delays_every_status():
    gc.disable()
    b = _box(delay_ms=8.0)
    try:
        p = _host(b)
        _run(p, 0.3)
        t_box = p.read().t  # box time of the newest status the host has
        t_now = b.plant.data.time  # the box's own clock now
        p.close()
    finally:
        b.stop()
        gc.enable()
    assert 0.006 <= t_now - t_box <= 0.05  # the 8 ms delay, plus a tick or a VM stall
    assert p.diagnostics()[D["plant_fault"]] == 0


@pytest.mark.wallclock("the UDP link timing (loss, watchdog, delay) against the emulator")
def test_the_dead_after_option_silences_the_box_for_good():
    gc.disable()
    b = _box(dead_after_s=0.4)
    try:
        p = _host(b)
        t0 = time.monotonic()
        while not p.diagnostics()[D["plant_fault"]] and time.monotonic() - t0 < 2.0:
            _run(p, 0.01)
        took = time.monotonic() - t0
        p.activate()  # a reset does not bring a dead box back
        _run(p, FAULT_S + 0.1)
        still = p.diagnostics()[D["plant_fault"]]
        p.close()
    finally:
        b.stop()
        gc.enable()
    assert b.dead and 0.3 < took < 0.4 + FAULT_S + 0.3
    assert still == FAULT_SILENT


@pytest.mark.wallclock("the UDP link timing (the box's answer) against the emulator")
def test_a_nan_from_the_controllers_reaches_no_dac_and_is_a_fault_naming_the_joint(plant, box):
    """SPEC §10 on the hardware path: a controller's output made NaN (its gain, past
    validation) is refused by the compiled write: every D/A code 0, the fault latched
    naming the joint, the arm still; only a reset clears it."""
    import math

    import numpy as np

    from server.control.config import ControlConfig, Params
    from server.control.controller import Controller
    from server.control.gamepad import OperatorCommand
    from server.control.modes import PRESETS
    from server.control.tick import N_COLUMNS, tick
    from server.jit.codec import offset
    from server.plant.base import FAULT_NONFINITE

    ctrl = Controller(ControlConfig(**PRESETS["sc"]), 0.001)
    ctrl.p[offset(Params, "sc.b0")] = math.nan  # a controller gone wrong
    push = OperatorCommand((0.0, -0.05), (0.0, 0.0), True, False)
    row = np.zeros(N_COLUMNS)
    q0 = plant.read().q
    t_next = time.monotonic()
    for k in range(300):
        tick(plant, ctrl, push, k * 0.001, False, row)
        assert np.isfinite(row).all()  # the row logs what was applied: zero
        t_next += 0.001
        time.sleep(max(0.0, t_next - time.monotonic()))
    d = plant.diagnostics()
    assert d[D["plant_fault"]] == FAULT_NONFINITE and d[D["fault_joint"]] == 1  # q_u1
    assert fault_text(int(d[D["plant_fault"]]), int(d[D["fault_joint"]])).endswith("joint q_u1")
    assert box.cmd is not None and box.cmd.dac == (0, 0, 0, 0)  # what the box was sent
    assert ctrl.estop and max(abs(a - b) for a, b in zip(plant.read().q, q0, strict=True)) < 1e-3
    plant.clear_faults()
    assert plant.diagnostics()[D["plant_fault"]] == 0


def test_the_emulators_tick_leaves_no_cyclic_garbage():
    """`trep emulator` runs with the cyclic collector off (its pauses would silence the
    box): a tick must free everything by reference counting.  The plant's Python read
    made a reference cycle a tick (a nested function calling itself), and the emulator
    grew by 1.3 MB a second."""
    import gc
    import time

    from server.plant.emulator import EmulatorConfig, IOBoxEmulator

    box = IOBoxEmulator(EmulatorConfig(listen="127.0.0.1:0"), VM_CAL)
    try:
        for _ in range(50):
            box.tick(time.monotonic())
        gc.collect()
        gc.disable()
        try:
            for _ in range(500):
                box.tick(time.monotonic())
            assert gc.collect() == 0
        finally:
            gc.enable()
    finally:
        box.sock.close()


def test_a_box_that_ticks_late_applies_only_the_commands_that_had_arrived_by_each_tick():
    """The emulator descheduled for a few ticks (a shared VM): its catch-up ticks each
    take the commands that had come by the time that tick was due, not the newest of
    the backlog, which would drive the stalled ticks with commands from their future."""
    from server.plant.protocol import SUPPORTED, Command

    b = IOBoxEmulator(EmulatorConfig(listen="127.0.0.1:0"), VM_CAL)  # (not started)
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as host:
            host.bind(("127.0.0.1", 0))
            host.sendto(Hello(1, min(SUPPORTED), max(SUPPORTED)).pack(), b.address)
            time.sleep(0.01)
            b.tick(time.monotonic())
            assert b.peer == host.getsockname()
            sent = []
            for seq in (1, 2, 3):
                sent.append(time.monotonic())
                host.sendto(Command(seq, 0, (100 * seq, 0, 0, 0)).pack(), b.address)
                time.sleep(0.004)
            now = time.monotonic()  # the box wakes only now, three commands behind
            for due, seq in zip(sent, (1, 2, 3), strict=True):
                b.tick(now, due + 0.002)
                assert b.cmd is not None and b.cmd.seq == seq
            assert b.rx == 3 and not b.watchdog
    finally:
        b.sock.close()
