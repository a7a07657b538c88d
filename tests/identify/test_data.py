"""A fit's segments (data.segment_spans): every SEGMENT_S, but none across a stretch the
I/O box said nothing of, where which commands drove the steps is only a guess."""

from __future__ import annotations

import numpy as np
import pytest

from server.identify.data import UNSAID, Measured, base_at, segment_spans
from server.identify.fit import identify
from server.identify.params import IdentifyError
from server.plant.calibration import load_calibration
from server.plant.sim import DEFAULT_MODEL

N, SEG, EDGE = 20_000, 3_000, 50


def _rec(io_lag: np.ndarray | None) -> Measured:
    z = np.zeros((N, 4))
    return Measured("r", 0.001, np.arange(N) * 0.001, z, z, np.zeros(N), 1, io_lag=io_lag)


def _said(*held: tuple[int, int]) -> np.ndarray:
    lag = np.ones(N)
    for a, b in held:
        lag[a:b] = np.nan
    return lag


def test_a_run_the_box_reported_all_through_is_cut_every_segment():
    grid = [(k, min(k + SEG, N - EDGE)) for k in range(EDGE, N - SEG // 2, SEG)]
    assert segment_spans(_rec(None), SEG, EDGE) == grid
    assert segment_spans(_rec(_said((4_000, 4_002), (9_000, 9_001))), SEG, EDGE) == grid


def test_a_silent_stretch_ends_a_segment_and_the_next_starts_after_it():
    after = 5_000 + UNSAID + EDGE
    spans = segment_spans(_rec(_said((5_000, 5_000 + UNSAID))), SEG, EDGE)
    assert spans[:3] == [(50, 3_050), (3_050, 5_000), (after, after + SEG)]
    for k0, k1 in spans:  # none reaches into it, nor reads its start's speeds from it
        assert k1 <= 5_000 or k0 - EDGE >= 5_000 + UNSAID


def test_a_piece_too_short_is_left_out():
    spans = segment_spans(_rec(_said((4_000, 4_010), (5_000, 5_010))), SEG, EDGE)
    starts = [k0 for k0, _ in spans]
    assert 4_060 not in starts and 5_060 in starts  # (4 060..5 000 is under half a segment)
    assert all(k1 - k0 >= SEG // 2 for k0, k1 in spans)


def test_a_run_with_no_segment_the_box_reported_on_is_refused_saying_why():
    said = _said(*((k, k + UNSAID) for k in range(1_000, N, 1_000)))
    cmd = np.full((N, 4), 0.1)
    t, z = np.arange(N) * 0.001, np.zeros(N)
    m = Measured("r", 0.001, t, cmd, np.zeros((N, 4)), z, 1, io_lag=said)
    with pytest.raises(IdentifyError, match="said nothing of a stretch"):
        identify([m], DEFAULT_MODEL, load_calibration(), ("base.stiffness",))


def test_a_silent_stretch_to_the_run_s_end_ends_it_there():
    spans = segment_spans(_rec(_said((N - 2_000, N))), SEG, EDGE)
    assert spans[-1][1] <= N - 2_000 and all(k1 - k0 >= SEG // 2 for k0, k1 in spans)


@pytest.mark.parametrize("phase", np.linspace(0.0, 2.0 * np.pi, 8, endpoint=False))
def test_a_segment_starts_where_the_gauge_says_the_base_is_and_how_fast_it_swings(phase):
    """data.base_at on the base's own swing (1.77 Hz, 1 mm): its reading, rate and
    curvature at a tick within 0.2 % of the swing's (a parabola through ±50 ms read
    the rate up to 3 % low: that was D_b ~1 % low through the emulator)."""
    w = 2.0 * np.pi * 1.77
    t = np.arange(N) * 0.001
    x = 1e-3 * np.sin(w * t + phase)
    z = np.zeros((N, 4))
    rec = Measured("r", 0.001, t, z, z, x, 1, io_lag=None)
    k = 5_000
    y, dy, ddy = base_at(rec, k)
    assert y == pytest.approx(x[k], abs=2e-3 * 1e-3)
    assert dy == pytest.approx(1e-3 * w * np.cos(w * t[k] + phase), abs=2e-3 * 1e-3 * w)
    assert ddy == pytest.approx(-(w**2) * x[k], abs=2e-3 * 1e-3 * w**2)
