"""The identification benchmarks (SPEC §9, §14): one calibration run on the shipped
testbed-like truth, identified; the worst error of K_b and the gauge gain against that
truth, and the phantom at 6 s on it with the controllers on the fitted model (the
nominal model's figure beside it)."""

from __future__ import annotations

import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import mujoco

from server.plant.calibration import load_calibration
from server.plant.sim import TESTBED_LIKE, load_model

Progress = Callable[[str], None]


def truth_values() -> dict[str, float]:
    """The testbed-like truth as its files say (the sim path's gauge is the host's)."""
    m = mujoco.MjModel.from_xml_path(str(TESTBED_LIKE))
    return {
        "base.stiffness": float(m.jnt_stiffness[0]),
        "base.damping": float(m.dof_damping[0]),
        "payload.u": float(m.body("u_tip_payload").mass[0]),
        "payload.l": float(m.body("l_tip_payload").mass[0]),
        "gauge.gain": load_calibration().strain.volts_per_metre,
    }


def bench_identify(
    progress: Progress, calibration_s: float = 90.0, phantom_s: float = 20.0
) -> dict[str, Any]:
    from server.tools.phantom_errors import phantom_errors
    from server.tools.robustness import fitted_model

    with tempfile.TemporaryDirectory(prefix="trep-bench-id-") as tmp:
        t0 = time.perf_counter()
        model, fit = fitted_model(TESTBED_LIKE, Path(tmp), calibration_s, progress)
        wall = time.perf_counter() - t0
        err = {n: 100 * abs(fit[n]["value"] - v) / v for n, v in truth_values().items()}
        onboard = load_model(TESTBED_LIKE)
        fitted = phantom_errors("trep", "sc", 6.0, phantom_s, onboard=onboard, belief=model)
        nominal = phantom_errors("trep", "sc", 6.0, phantom_s, onboard=onboard)
    progress(
        f"identify: K_b {err['base.stiffness']:.2f} %, gauge {err['gauge.gain']:.2f} %; "
        f"phantom p95 {fitted['tip_err_p95_mm']:.3f} mm fitted, "
        f"{nominal['tip_err_p95_mm']:.3f} mm nominal"
    )
    return {
        "identify_err_pct_max": max(err["base.stiffness"], err["gauge.gain"]),
        "identify_err_pct": err,
        "identify_fit_s": fit["seconds"],
        "identify_calibrate_s": wall,
        "mismatch_phantom_p95_mm": fitted["tip_err_p95_mm"],
        "mismatch_phantom_nominal_p95_mm": nominal["tip_err_p95_mm"],
    }
