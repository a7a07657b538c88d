"""Shared helpers: run a replay in-process and look at its log by column name."""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Sequence
from pathlib import Path

import pytest

from server.tools.analysis import Log
from server.tools.inputs import Segment, track_from_segments
from server.tools.replay import make_config, run_replay
from tests.machine_lock import MACHINE, browser_turn

ARTIFACTS = Path(__file__).resolve().parent.parent / "test-artifacts"
# The browser tests' screenshots: under test-artifacts/ (untracked) on every run;
# `make screenshots` writes the docs' own (docs/screenshots/) on purpose.
SCREENSHOTS = Path(os.environ.get("TREP_SCREENSHOTS") or ARTIFACTS / "screenshots")
SCREENSHOTS.mkdir(parents=True, exist_ok=True)


def replay(segments: Sequence[Segment], preset: str = "sc", overrides: Iterable[str] = ()) -> Log:
    cfg = make_config(preset, list(overrides))
    return Log(run_replay(track_from_segments(segments), cfg))


def report(name: str, figures: dict) -> None:
    """Measured figures go to test-artifacts/<name>.json so a run leaves its numbers."""
    ARTIFACTS.mkdir(exist_ok=True)
    (ARTIFACTS / f"{name}.json").write_text(json.dumps(figures, indent=2, default=float))


@pytest.fixture
def artifacts() -> Path:
    ARTIFACTS.mkdir(exist_ok=True)
    return ARTIFACTS


def pytest_sessionstart(session):
    """The compiled tick, compiled (or loaded) once for the whole suite, before any
    test or any server it starts needs it."""
    import gc

    from server.control.tick import warm_up

    warm_up()
    # numba's registries are hundreds of thousands of objects: out of the cyclic
    # collector's reach, so its passes do not stall the tests' own page clients
    # (a 100 ms stall loses a driver its lease).
    gc.collect()
    gc.freeze()


_RERUNS: list[tuple[str, str]] = []  # (node id, what failed) of each attempt rerun


def pytest_runtest_logreport(report):
    """A failed attempt that is rerun, kept with its failure: pytest-rerunfailures reports
    only the test's name.  Its text goes to test-artifacts/reruns/, its crash line to
    the summary (where the attempts' reports arrive: the controller under xdist)."""
    if report.outcome != "rerun" or os.environ.get("PYTEST_XDIST_WORKER"):
        return
    crash = getattr(report.longrepr, "reprcrash", None)
    _RERUNS.append((report.nodeid, crash.message if crash else str(report.longrepr)[-300:]))
    folder = ARTIFACTS / "reruns"
    folder.mkdir(parents=True, exist_ok=True)
    name = "".join(c if c.isalnum() or c in "._-" else "_" for c in report.nodeid)[-150:]
    with (folder / f"{name}.txt").open("a") as f:
        f.write(f"--- a failed attempt ({report.when})\n{report.longreprtext}\n")


def pytest_terminal_summary(terminalreporter):
    if _RERUNS:
        terminalreporter.section("what each rerun attempt failed on")
        for nodeid, message in _RERUNS:
            terminalreporter.write_line(f"{nodeid}: {message.splitlines()[0][:400]}")


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_setup(item):
    """Each attempt holds the machine (tests/machine_lock.py): a rerun alone, and a test
    marked `alone` (its figure needs a share of the CPU it names) on every attempt."""
    rerun = getattr(item, "execution_count", 1) > 1
    MACHINE.take(exclusive=rerun or item.get_closest_marker("alone") is not None)
    yield


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_teardown(item, nextitem):
    try:
        yield
    finally:
        MACHINE.release()


def _group_for_xdist(config, items) -> None:
    """The node ids xdist's loadgroup schedules by: the browser group's end in
    "@browser", an `xdist_group`'s in its name, and every id is unique.  (xdist 3.8
    writes its group suffix into `item._nodeid`, which pytest 9 no longer reads: its ids
    are `item._id`.)"""
    from _pytest.nodeid import NodeId

    if not getattr(config.option, "loadgroup", False):
        return
    root = Path(config.rootpath)
    for item in items:
        nodeid = item.nodeid
        # (schemathesis's cases share one id, their names apart: loadgroup keys its work
        # by id and would run one of them)
        if not nodeid.endswith(item.name):
            nodeid = f"{nodeid.rpartition('::')[0]}::{item.name}"
        where = Path(item.path).relative_to(root).as_posix()
        if where.startswith(BROWSER_TURN):
            nodeid += "@browser"
        elif (group := item.get_closest_marker("xdist_group")) is not None:
            nodeid += f"@{group.args[0]}"
        elif _module_scoped(item):  # (its module's fixture made once, on one worker)
            nodeid += f"@{where}"
        if nodeid != item.nodeid:
            item._id = NodeId.parse(nodeid)


def _module_scoped(item) -> bool:
    """Whether the test uses a module-scoped fixture (a server, a recording, a fit):
    its module's tests then run on one worker, which makes it once, not once each."""
    info = getattr(item, "_fixtureinfo", None)
    defs = info.name2fixturedefs.values() if info is not None else ()
    return any(d and d[-1].scope == "module" for d in defs)


# The modules that take the browser turn (tests/machine_lock.py) for their whole life,
# their servers too, all on one of the suite's workers (`--dist loadgroup`): spread over
# both, a worker waiting for the other's browser module sat idle for much of the run.
BROWSER_TURN = (
    # one console and one busy Chromium page at once beside the other workers' tests:
    # three of each on 2 cores starved the pages (load average 30-50, page loads timing
    # out after 30 s in test after test)
    "tests/browser/",
    # the twin predicts in real time beside its console: beside a browser module its
    # predictions fell behind, three attempts running (tip p95 0.65 mm; a mode change
    # foretold 21 mm off)
    "tests/console/test_phantom_live.py",
    # the emulated box beside a real-time host loop: beside a browser module each
    # attempt's fit missed K_b (319.2 [319.0, 319.4] of 320) though the box kept its
    # clock; most likely the host's command reached the box a tick late at times
    "tests/identify/test_calibrate_hardware.py",
    # `alone` pauses the other worker's tests, not a browser module's live console: in
    # one suite run the unlocked host's commands landed in time on 99.4-100 % of ticks
    # in all three attempts (alone, 63-79 %): most likely a box that re-anchored beside
    # such a console, which moves the phase the test sets
    "tests/plant/test_beat.py",
)


@pytest.fixture(scope="module", autouse=True)
def _browser_turn(request):
    """A BROWSER_TURN module's turn, taken before its own fixtures start anything."""
    where = Path(request.path).relative_to(request.config.rootpath).as_posix()
    if not where.startswith(BROWSER_TURN):
        yield
        return
    with browser_turn():
        yield


@pytest.hookimpl(tryfirst=True)  # (before xdist's own hook reads the groups)
def pytest_collection_modifyitems(config, items):
    """A test whose assertion depends on wall-clock timing on a shared VM (a deadline,
    a link's timeout, a browser's frame rate) says so with its reason:
    `@pytest.mark.wallclock("why")`; only those may rerun (twice, pytest-rerunfailures;
    a rerun runs with the machine to itself).
    Every other test passes first time."""
    _group_for_xdist(config, items)
    for item in items:
        for mark in item.iter_markers("wallclock"):
            reason = mark.args[0] if mark.args else mark.kwargs.get("reason", "")
            if not isinstance(reason, str) or len(reason.strip()) < 10:
                raise pytest.UsageError(f"{item.nodeid}: @pytest.mark.wallclock needs its reason")
            item.add_marker(pytest.mark.flaky(reruns=2, reruns_delay=2))
            break
        if item.get_closest_marker("alone") and not item.get_closest_marker("wallclock"):
            raise pytest.UsageError(f"{item.nodeid}: `alone` is for a wall-clock test")
        if item.get_closest_marker("flaky") and not item.get_closest_marker("wallclock"):
            raise pytest.UsageError(f"{item.nodeid}: a rerun needs @pytest.mark.wallclock(reason)")
