"""Shared helpers: run a replay in-process and look at its log by column name."""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from pathlib import Path

import pytest

from server.tools.analysis import Log
from server.tools.inputs import Segment, track_from_segments
from server.tools.replay import make_config, run_replay

ARTIFACTS = Path(__file__).resolve().parent.parent / "test-artifacts"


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


# Modules whose tests measure deadlines, link timing or browser latency on real
# processes: on a shared VM the host can steal the CPU for tens of ms, so these run up
# to three times (pytest-rerunfailures).  Every other test runs once.
REALTIME_MODULES = (
    "tests/browser/",
    "tests/plant/test_hardware.py",
    "tests/plant/test_hardware_e2e.py",
    "tests/console/test_serve.py",
    "tests/recording/test_serve_recording.py",
    "tests/control/test_loop.py",
    "tests/console/test_lease.py",
    "tests/console/test_app.py",
    "tests/tools/test_bench.py",
    "tests/tools/test_soak.py",
)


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


def pytest_collection_modifyitems(config, items):
    for item in items:
        path = str(item.path).replace("\\", "/")
        if any(m in path for m in REALTIME_MODULES):
            item.add_marker(pytest.mark.realtime)
            item.add_marker(pytest.mark.flaky(reruns=2, reruns_delay=2))
