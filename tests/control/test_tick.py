"""The one tick: the live loop's `tick` (one compiled call through the plant's kernel),
the plant interface from Python (`Plant.read` → control_tick → `Plant.write`) and the
replay's compiled batch `run_ticks` give the same rows, bit for bit;
the compile cache is announced when it is built and quietly loaded after."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from server.control import tick as tk
from server.control.config import ControlConfig
from server.control.controller import Controller
from server.control.gamepad import OperatorCommand
from server.control.limits import as_slots
from server.control.modes import PRESETS
from server.jit import CACHE_DIR, library_path
from server.jit.codec import flat
from server.plant.sim import SimConfig, SimPlant
from server.signals import LOG_COLUMNS

# a command track: a push up, a sweep through the singularity, a release, a push, then
# the operator gone (halt) while still pushing
TIMES = np.array([0.0, 0.05, 0.4, 0.7, 0.75, 0.9])
CMDS = np.array(
    [
        [0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        [0.0, 0.06, 0.02, 0.0, 1.0, 0.0],
        [0.05, -0.04, -0.03, 0.03, 1.0, 0.0],
        [0.0, 0.0, 0.0, 0.0, 1.0, 0.0],
        [0.04, 0.04, 0.0, 0.0, 1.0, 0.0],
        [0.0, 0.0, 0.0, 0.0, 0.0, 0.0],  # gone: the loop's gate has made it neutral
    ]
)
HALTS = np.array([False, False, False, False, False, True])
N = 1200


def _via_interface(plant, ctrl, cmd, t, halt, row) -> None:
    """A tick through the plant interface from Python: the plants' library's read and
    write around numba's own compile of control_tick."""
    r = plant.read()
    tr, q, dq = r.truth, as_slots(r.q), as_slots(r.dq)
    s = tk.control_tick(ctrl.params, ctrl.state, t, q, dq, r.defl, False, tr.x_b, tr.dx_b,
                        as_slots(tr.q), as_slots(tr.dq), cmd, halt, row)  # fmt: skip
    ctrl.s[:] = flat(s)
    plant.write(tuple(row[tk.DQ_CMD : tk.DQ_CMD + 4]))


def _live(preset: str, one=tk.tick) -> np.ndarray:
    plant = SimPlant(SimConfig())
    plant.configure()
    plant.activate()
    ctrl = Controller(ControlConfig(**PRESETS[preset]), plant.control_dt)
    rows = np.zeros((N, tk.N_COLUMNS))
    r = -1
    for k in range(N):
        t = k * plant.control_dt
        while r + 1 < len(TIMES) and TIMES[r + 1] <= t + 1e-9:
            r += 1
        c = CMDS[r]
        cmd = OperatorCommand((c[0], c[1]), (c[2], c[3]), bool(c[4]), bool(c[5]))
        one(plant, ctrl, cmd, t, bool(HALTS[r]), rows[k])
    return rows


def _batch(preset: str, pieces: int) -> np.ndarray:
    plant = SimPlant(SimConfig())
    plant.configure()
    plant.activate()
    ctrl = Controller(ControlConfig(**PRESETS[preset]), plant.control_dt)
    rows = np.zeros((N, tk.N_COLUMNS))
    step = N // pieces
    for k0 in range(0, N, step):
        tk.run_ticks(plant, ctrl, TIMES, CMDS, HALTS, rows[k0 : k0 + step], k0)
    return rows


def test_the_live_tick_and_the_compiled_batch_agree_bit_for_bit():
    for preset in ("sc", "reactionless-dual", "vs-lower", "dls"):
        live = _live(preset)
        assert np.ptp(live[:, LOG_COLUMNS.index("q_u2")]) > 0.01, preset  # it moved
        np.testing.assert_array_equal(live, _live(preset, _via_interface), err_msg=preset)
        np.testing.assert_array_equal(live, _batch(preset, 1), err_msg=preset)
        np.testing.assert_array_equal(live, _batch(preset, 3), err_msg=preset)  # in pieces


def test_the_built_tick_gives_the_bits_of_numbas_own_compile():
    """The library (compiled ahead of time) and numba's just-in-time form of the same
    source agree to the last bit: one tick, two ways of loading it."""
    from server.control.modelcheck import analytic_model
    from server.control.modes import DEFAULT_PRESET, preset
    from server.plant.sim import DEFAULT_MODEL, REDUNDANT_MODEL

    for name, path in (("sc", DEFAULT_MODEL), ("reactionless-dual", DEFAULT_MODEL),
                       (DEFAULT_PRESET[3], REDUNDANT_MODEL)):  # fmt: skip
        runs = []
        for entry in ("library", "jit"):
            plant = SimPlant(SimConfig(model_path=path))
            plant.configure()
            plant.activate()
            n = plant.links_u
            cfg = ControlConfig(links_u=n, **preset(name, n))
            ctrl = Controller(cfg, plant.control_dt, analytic_model(plant.model))
            rows = np.zeros((N, tk.N_COLUMNS))
            if entry == "library":
                tk.run_ticks(plant, ctrl, TIMES, CMDS, HALTS, rows)
            else:
                plant.prepare(N)
                _, run = tk._entries(plant.kernel)
                run(ctrl.p, ctrl.s, plant.kernel_args(), TIMES, CMDS, HALTS, 0, ctrl.dt, rows)
            runs.append(rows)
        assert np.ptp(runs[0][:, LOG_COLUMNS.index("q_u2")]) > 0.01, name  # it moved
        np.testing.assert_array_equal(runs[0], runs[1], err_msg=name)


def test_the_row_columns_are_where_signals_puts_them():
    rows = _live("sc")
    col = {c: rows[:, i] for i, c in enumerate(LOG_COLUMNS)}
    dt = 0.001
    np.testing.assert_array_equal(col["t"], np.arange(N) * dt)
    assert col["q_u1"][0] == np.float64(np.pi / 2) and col["q_l1"][0] == np.float64(np.pi / 2)
    assert set(np.unique(col["deadman"])) == {0.0, 1.0}
    assert set(np.unique(col["sigma_u"])) <= {-1.0, 1.0}
    pushed = col["cmd_u_y"] > 0
    assert pushed.any() and (col["dq_cmd_u1"][pushed] != 0).any()
    assert col["dx_b"].std() > 0 and col["defl_meas"].std() > 0
    # the halt (the operator gone while pushing): the command zeroed in the tick it came
    k = round(0.9 / dt)
    assert np.any(rows[k - 1, tk.DQ_CMD : tk.DQ_CMD + 4] != 0.0)
    assert np.all(rows[k, tk.DQ_CMD : tk.DQ_CMD + 4] == 0.0)


def test_a_cold_cache_is_announced_and_a_warm_one_is_not(tmp_path):
    """Two replays started together on a cache with no built library: one builds the
    tick (and says so), the other waits for it and loads it; a third says nothing.

    numba's per-function cache is copied from this session's (whose warm-up built the
    library from nothing on a fresh machine): what the build costs here is the library's
    own (5 s, not 20 s of compiling every function again under the suite's load)."""
    trep = shutil.which("trep") or str(Path(sys.executable).with_name("trep"))
    src = Path(__file__).resolve().parents[2] / "server" / "tools" / "data" / "demo-input.csv"
    shutil.copytree(CACHE_DIR, tmp_path / "cache" / CACHE_DIR.name,
                    ignore=shutil.ignore_patterns("*.so", "*.lock"))  # fmt: skip
    env = dict(os.environ, TREP_JIT_CACHE=str(tmp_path / "cache"))

    def replay(name: str) -> subprocess.Popen[str]:
        return subprocess.Popen(
            [trep, "replay", str(src), "--preset", "sc", "--out", str(tmp_path / name), "-q"],
            stderr=subprocess.PIPE, text=True, env=env,
        )  # fmt: skip

    together = [replay("a.csv"), replay("b.csv")]
    errs = [p.communicate(timeout=600)[1] for p in together]
    assert [p.returncode for p in together] == [0, 0], errs
    built = [e for e in errs if "compiling the control tick for this machine" in e]
    assert len(built) == 1, errs  # one build, the other process waited for it
    assert "compiled the control tick in" in built[0]
    # the compiler's own commands stay quiet, and the process's logging is as it was
    assert all("gcc" not in e and "INFO trep: replayed" in e for e in errs)
    assert (tmp_path / "a.csv").read_bytes() == (tmp_path / "b.csv").read_bytes()
    third = replay("c.csv")
    err = third.communicate(timeout=600)[1]
    assert third.returncode == 0 and "compiling" not in err and "compiled" not in err
    # One build serves every entry point: `trep serve` after this replay just loads it.
    ask = (
        "from server.control.tick import LIBRARY; from server.jit import library_path; "
        "print(library_path(LIBRARY).is_file())"
    )
    proc = subprocess.run([sys.executable, "-c", ask], capture_output=True, text=True, env=env,
                          timeout=60, check=True)  # fmt: skip
    assert proc.stdout.strip() == "True"
    assert library_path(tk.LIBRARY).is_file()  # this session's cache: the suite's warm-up


def test_a_replay_runs_the_built_tick_without_numba(tmp_path):
    """numba's import and first use (0.4 s) stay out of a replay's process: the tick is
    the built library, and nothing else of a replay is compiled."""
    src = Path(__file__).resolve().parents[2] / "server" / "tools" / "data" / "demo-input.csv"
    out = tmp_path / "o.csv"
    script = (
        "import sys\n"
        "from server.cli import main\n"
        f"rc = main(['replay', {str(src)!r}, '--preset', 'sc', '--out', {str(out)!r}, '-q'])\n"
        "print(rc, sorted(m for m in sys.modules if m.split('.')[0] in ('numba', 'llvmlite')))\n"
    )
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          timeout=120, check=True)  # fmt: skip
    assert proc.stdout.strip() == "0 []", proc.stdout + proc.stderr[-2000:]
    assert out.stat().st_size > 0


def test_the_built_tick_lets_go_of_the_gil():
    """A replay's writer thread formats one piece while the next is simulated: the
    library's entry points release the GIL, as numba's `nogil` functions do."""
    import threading
    import time

    plant = SimPlant(SimConfig())
    plant.configure()
    plant.activate()
    ctrl = Controller(ControlConfig(**PRESETS["sc"]), plant.control_dt)
    rows = np.zeros((20_000, tk.N_COLUMNS))
    seen: list[float] = []
    stop = threading.Event()

    def count() -> None:
        while not stop.is_set():
            seen.append(time.perf_counter())
            time.sleep(0.001)

    other = threading.Thread(target=count)
    other.start()
    time.sleep(0.01)
    t0 = time.perf_counter()
    tk.run_ticks(plant, ctrl, TIMES, CMDS, HALTS, rows)
    t1 = time.perf_counter()
    stop.set()
    other.join()
    inside = [t for t in seen if t0 < t < t1]
    assert t1 - t0 > 0.02  # 20 s of simulation: long enough to see the other thread run
    assert len(inside) >= 3, (len(inside), t1 - t0)


def test_run_ticks_refuses_arrays_the_library_cannot_index():
    plant = SimPlant(SimConfig())
    plant.configure()
    plant.activate()
    ctrl = Controller(ControlConfig(**PRESETS["sc"]), plant.control_dt)
    rows = np.zeros((10, tk.N_COLUMNS))
    before = plant.data.time
    for bad in (
        dict(out=np.zeros((20, tk.N_COLUMNS))[::2]),  # not contiguous
        dict(out=np.zeros((10, tk.N_COLUMNS), dtype=np.float32)),
        dict(out=np.zeros((10, tk.N_COLUMNS - 1))),
        dict(halts=HALTS.astype(np.int8)),
        dict(cmds=CMDS[:, :5].copy()),
        dict(times=TIMES[:3].copy()),
        dict(cmds=np.asfortranarray(CMDS)),
    ):
        args = dict(times=TIMES, cmds=CMDS, halts=HALTS, out=rows) | bad
        with pytest.raises(TypeError, match="run_ticks: "):
            tk.run_ticks(plant, ctrl, args["times"], args["cmds"], args["halts"], args["out"])
    assert plant.data.time == before  # nothing moved


def test_a_nan_from_the_controllers_stops_everything_and_is_a_plant_fault_naming_the_joint():
    """SPEC §10 on the sim: a controller's output made NaN (its gain set past validation,
    as a bug would) reaches no servo: every command zero in that tick, the row finite,
    the limit flag and the plant fault naming the joint, the e-stop latched."""
    import math

    from server.control.config import Params
    from server.control.gamepad import OperatorCommand
    from server.control.limits import LIMIT_NONFINITE
    from server.jit.codec import offset
    from server.plant.base import DIAG_FIELDS, FAULT_NONFINITE

    plant = SimPlant(SimConfig())
    plant.configure()
    plant.activate()
    ctrl = Controller(ControlConfig(**PRESETS["sc"]), plant.control_dt)
    row = np.zeros(tk.N_COLUMNS)
    push = OperatorCommand((0.0, -0.05), (0.0, 0.0), True, False)
    for k in range(200):  # it moves
        tk.tick(plant, ctrl, push, k * 0.001, False, row)
    assert abs(row[tk.DQ_CMD + 1]) > 0.05
    ctrl.p[offset(Params, "sc.b0")] = math.nan
    tk.tick(plant, ctrl, push, 0.2, False, row)
    col = dict(zip(LOG_COLUMNS, row, strict=False))
    assert (
        np.isfinite(row).all()
        and [col[f"dq_cmd_{j}"] for j in ("u1", "u2", "l1", "l2")] == [0.0] * 4
    )
    assert int(col["limit_flags"]) & LIMIT_NONFINITE and col["estop"] == 1.0
    assert plant.data.ctrl.tolist() == [0.0] * 4
    diag = dict(zip(DIAG_FIELDS, plant.diagnostics(), strict=True))
    assert diag["plant_fault"] == FAULT_NONFINITE and diag["fault_joint"] == 1
    for k in range(300):  # latched: nothing moves until a reset
        tk.tick(plant, ctrl, push, 0.201 + k * 0.001, False, row)
    assert plant.data.qvel[1:].tolist() == pytest.approx([0.0] * 4, abs=1e-3)
    assert ctrl.estop and plant.diagnostics()[0] == FAULT_NONFINITE
