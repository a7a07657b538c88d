"""The log metrics on synthetic signals whose answers are known."""

from __future__ import annotations

import numpy as np
import pytest

from server.signals import LOG_COLUMNS
from server.tools.analysis import Log, joint_travel, peak_deflection, release_time, settle_time


def _log(n: int = 5000, **cols: np.ndarray) -> Log:
    data = np.zeros((n, len(LOG_COLUMNS)))
    data[:, 0] = np.arange(n) * 1e-3
    for k, v in cols.items():
        data[:, LOG_COLUMNS.index(k)] = v
    return Log(data)


def test_settle_time_of_an_exponential_decay():
    t = np.arange(5000) * 1e-3
    x = np.where(t < 1.0, 1e-3 * np.sin(20 * t), 1e-3 * np.exp(-(t - 1.0) / 0.2))
    amp, settle = settle_time(_log(x_b=x), 1.0)
    assert amp == pytest.approx(1e-3, rel=1e-3)
    assert settle == pytest.approx(0.2 * np.log(20), abs=2e-3)  # e^(-t/τ) = 5 %


def test_release_peak_and_travel():
    t = np.arange(5000) * 1e-3
    cmd = np.where((t > 1.0) & (t < 2.0), 0.05, 0.0)
    log = _log(cmd_u_y=cmd, x_b=np.where(t < 3, 2e-3 * np.sin(t), 0.0), q_u1=t)
    assert release_time(log, 1.5) == pytest.approx(2.0)
    with pytest.raises(ValueError, match="never released"):
        release_time(_log(cmd_u_y=np.ones(5000)), 0.0)
    assert peak_deflection(log) == pytest.approx(2e-3, rel=1e-3)
    assert joint_travel(log, "u") == pytest.approx(4.999, rel=1e-3)
