"""The phantom's re-sync pace (SPEC §12, #38) beside a CPU hog: counted in CPU seconds,
so a busy machine thins it only where half a core is not free.  A module of its own: no
console of another test's is alive beside it."""

from __future__ import annotations

import pytest

from tests.conftest import report
from tests.machine_lock import browser_turn


@pytest.fixture(scope="module", autouse=True)
def _not_beside_a_browser_module():
    with browser_turn():
        yield


@pytest.mark.wallclock("a phantom re-synced at 10 Hz beside a CPU hog, in wall-clock time")
@pytest.mark.alone  # (half a core free beside the hog: not with the other worker's tests)
def test_the_resync_pace_holds_beside_a_cpu_hog():
    """SPEC §12, #38: the twin re-syncs within its share of a core counted in CPU
    seconds, not wall time: with another process spinning on one of the two cores (half
    a core still free) the phantom holds ≥ 10 re-syncs a second through an 8 s round
    trip with its band, the ensemble within half a core, the band still covering."""
    import subprocess
    import sys

    from server.tools.bench_phantom import phantom_live

    hog = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        got = phantom_live(8.0, lambda _line: None, 8)
    finally:
        hog.kill()
        hog.wait()
    report("phantom-beside-a-hog", got)
    assert got["phantom_error"] is None
    assert got["phantom_resync_hz"] >= 10.0, got
    assert got["phantom_ensemble_cpu_share_8s"] <= 0.5, got
    assert got["phantom_cpu_share_8s"] <= 1.0, got  # (the twin's half and the band's)
    assert got["phantom_live_band_coverage"] >= 0.9, got
