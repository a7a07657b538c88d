"""The calibration run's excitation (SPEC §14): operator input that goes through the
loop like any drive (every §10 guard acts), one arm then the other, with sweeps, steps
and reversals at half the speed limit, and the base left to ring down after each arm.
Its modes: both arms teleoperated by SC, no vibration suppression (the base's own
decay is what is measured), the joint-speed limit halved."""

from __future__ import annotations

import numpy as np

from server.inputfile import InputTrack
from server.signals import N_AXES, N_BUTTONS

DEADMAN = 4  # the standard mapping's LB, InputConfig.deadman_button's default
RATE_HZ = 100.0
MIN_S, MAX_S, DEFAULT_S = 60.0, 120.0, 90.0  # SPEC §14's run
SHORTEST_S = 20.0  # what still shows the base ring down after each arm (tests)
# What a calibration run sets on top of preset `sc` (dotted --set keys).
SETTINGS = ("lower.role=teleop", "limits.dq_max=1.5", "sc.dq_cap=1.5")
PRESET = "sc"
# ... by the upper arm's links: the redundant arm's teleoperation without reactionless
# motion or suppression (the base's own response is what is measured)
PRESETS = {2: PRESET, 3: "redundant-free"}
AMPLITUDE = 0.6  # stick: 0.048 m/s at the tip after the deadzone


def _multisine(t: np.ndarray, freqs: tuple[float, ...], phase: float) -> np.ndarray:
    s = sum(np.sin(2 * np.pi * f * t + phase + 1.7 * i) for i, f in enumerate(freqs))
    return s / len(freqs) * np.sqrt(2.0)


def _arm(t: np.ndarray, seconds: float, seed: int) -> np.ndarray:
    """(len(t), 2) stick for one arm over `seconds`: a retract out of the stretched
    (singular) home, a multisine sweep in x and y, steps, a hold; zero after."""
    rng = np.random.default_rng(seed)
    out = np.zeros((len(t), 2))
    retract = t < 1.0
    out[retract, 1] = 0.5  # +y down in the standard mapping: the tip comes in
    sweep = (t >= 1.0) & (t < 0.6 * seconds)
    ts = t[sweep]
    out[sweep, 0] = AMPLITUDE * _multisine(ts, (0.23, 0.61, 1.3, 2.7, 4.1), rng.uniform(0, 6))
    out[sweep, 1] = AMPLITUDE * _multisine(ts, (0.17, 0.47, 1.1, 2.3, 3.7), rng.uniform(0, 6))
    steps = (t >= 0.6 * seconds) & (t < 0.8 * seconds)
    k = np.floor((t[steps] - 0.6 * seconds) / 0.8).astype(int)
    signs = np.where(k % 2 == 0, 1.0, -1.0)
    out[steps, 0] = AMPLITUDE * signs
    out[steps, 1] = 0.25 * AMPLITUDE * np.where(k % 4 < 2, 1.0, -1.0)
    return np.clip(out, -1.0, 1.0)


def excitation(duration_s: float = DEFAULT_S, seed: int = 1) -> InputTrack:
    """`duration_s` (60-120 s) of input: 1 s still, the upper arm, the lower arm, each
    followed by its free decay (the deadman let go)."""
    if not SHORTEST_S <= duration_s <= MAX_S:
        raise ValueError(
            f"a calibration run lasts {MIN_S:.0f} to {MAX_S:.0f} s, not {duration_s:g}"
        )
    t = np.arange(0.0, duration_s, 1.0 / RATE_HZ)
    axes = np.zeros((len(t), N_AXES))
    buttons = np.zeros((len(t), N_BUTTONS))
    half = (duration_s - 1.0) / 2
    decay = min(12.0, 0.3 * half)
    for i, (a0, start) in enumerate(((0, 1.0), (2, 1.0 + half))):
        drive = half - decay
        inside = (t >= start) & (t < start + drive)
        stick = _arm(t[inside] - start, drive, seed + i)
        axes[inside, a0], axes[inside, a0 + 1] = stick[:, 0], stick[:, 1]
        buttons[inside, DEADMAN] = 1.0
    return InputTrack(t=t, axes=axes, buttons=buttons)
