"""The phantom's accuracy (SPEC §12): each confirmed state against the
phantom shown for its onboard time: the tip's and x_b's error, their p95, and the share
of the states that came down inside the band."""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from typing import Any

import numpy as np

from server.ground.ensemble import FLOOR_MM
from server.ground.twin import SHOWN, SHOWN_COL
from server.signals import ROW_COLUMNS

_C = {name: i for i, name in enumerate(ROW_COLUMNS)}
ERR_KEPT = 2000  # the error figures of the last 2000 confirmed states (p95 over them)


class Accuracy:
    """The errors of the last ERR_KEPT confirmed states, each checked once."""

    def __init__(self) -> None:
        self._errs: deque[tuple[float, float, float]] = deque(maxlen=ERR_KEPT)
        self._checked_t = -math.inf

    def restart(self) -> None:
        """A new session: its times start again."""
        self._checked_t = -math.inf

    def check(self, row: np.ndarray, path: Sequence[np.ndarray]) -> None:
        """The confirmed state `row` against the phantom as shown (`path`, its blocks of
        shown rows, oldest first), interpolated to the row's onboard time."""
        t = float(row[_C["t"]])
        if t <= self._checked_t or not path:
            return
        shown = np.concatenate(list(path))
        if not shown[0, 0] <= t <= shown[-1, 0]:
            return
        self._checked_t = t
        i = int(np.searchsorted(shown[:, 0], t))
        a, b = shown[max(i - 1, 0)], shown[min(i, len(shown) - 1)]
        w = 0.0 if b[0] == a[0] else (t - a[0]) / (b[0] - a[0])
        p = a + w * (b - a)
        tip = max(
            math.hypot(*(row[_C[f"ee_{a}_{x}"]] - p[SHOWN_COL[f"ee_{a}_{x}"]] for x in "xy"))
            for a in "ul"
        )
        # inside the band (NaN: no band there), to what its edge is read to
        band_mm = p[1 + len(SHOWN)] * 1e3 if len(p) > 1 + len(SHOWN) else math.nan
        inside = tip * 1e3 <= band_mm + FLOOR_MM if math.isfinite(band_mm) else math.nan
        self._errs.append((tip * 1e3, abs(row[_C["x_b"]] - p[SHOWN_COL["x_b"]]) * 1e3, inside))

    def figures(self) -> dict[str, Any] | None:
        if not self._errs:
            return None
        e = np.array(self._errs)
        return {
            "tip_mm": round(float(e[-1, 0]), 4),
            "x_b_mm": round(float(e[-1, 1]), 4),
            "tip_p95_mm": round(float(np.percentile(e[:, 0], 95)), 4),
            "x_b_p95_mm": round(float(np.percentile(e[:, 1], 95)), 4),
            "checked": len(e),
        } | _coverage(e[:, 2])


def _coverage(inside: np.ndarray) -> dict[str, Any]:
    """The band's: the share of the checked states (with a band) inside it."""
    banded = inside[np.isfinite(inside)]
    if not len(banded):
        return {}
    return {"band_coverage": round(float(np.mean(banded)), 4), "band_checked": len(banded)}
