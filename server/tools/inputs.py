"""Recorded-style stick inputs that ship with the project (60 Hz, like a browser pad).

`segments` are (duration s, axes (ax0..ax3), deadman held); the stick moves between
segments with a 0.1 s ramp, as a hand does.  Regenerate the shipped files with
`python -m server.tools.inputs`.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from server.inputfile import InputTrack, write_input_csv
from server.signals import N_BUTTONS

RATE_HZ = 60.0
RAMP_S = 0.1
DEADMAN = 4

Segment = tuple[float, tuple[float, float, float, float], bool]

# Through the singularity (SPEC §4.1, paper §5.3): leave the stretched home by
# pulling the stick back, push forward through θ2 = 0 on the held sign (the tip
# then moves against the stick: sign mismatch), release, push again (new sign),
# a sideways sweep, then let go and watch the base.
SINGULARITY: list[Segment] = [
    (0.5, (0.0, 0.0, 0.0, 0.0), False),
    (1.5, (0.0, 0.8, 0.0, 0.0), True),  # stick down = tip toward the base (-y)
    (0.5, (0.0, 0.0, 0.0, 0.0), True),
    (2.0, (0.0, -0.8, 0.0, 0.0), True),  # stick up = tip outward (+y): crosses θ2 = 0
    (0.5, (0.0, 0.0, 0.0, 0.0), True),
    (1.5, (0.0, -0.8, 0.0, 0.0), True),
    (1.0, (0.7, 0.3, 0.0, 0.0), True),
    (2.5, (0.0, 0.0, 0.0, 0.0), False),
]


# Toward the stretched singularity from a bent start, the stick held obliquely: the
# baselines lose the direction there, SC keeps it (tests and `trep bench` share it).
APPROACH: list[Segment] = [
    (0.2, (0.0, 0.0, 0.0, 0.0), False),
    (2.5, (0.5, -0.6, 0.0, 0.0), True),
    (0.3, (0.0, 0.0, 0.0, 0.0), False),
]
APPROACH_START = "sim.q0=[1.2, 0.9, 1.5707963267948966, 0.0]"


# The paper's manoeuvre (Fig. 4, "upper arm locus"): from home, a few strokes of
# the stick drawing a loop, then the stick released with the deadman held while
# the base settles (vibration suppression acts here), then let go.
LOCUS: list[Segment] = [
    (0.5, (0.0, 0.0, 0.0, 0.0), False),
    (0.3, (0.0, 0.0, 0.0, 0.0), True),
    (1.2, (0.0, 0.8, 0.0, 0.0), True),
    (1.0, (0.7, 0.0, 0.0, 0.0), True),
    (1.0, (0.0, -0.6, 0.0, 0.0), True),
    (1.0, (-0.7, 0.3, 0.0, 0.0), True),
    (0.8, (0.4, 0.4, 0.0, 0.0), True),
    (8.0, (0.0, 0.0, 0.0, 0.0), True),  # free decay to 5 % takes ~6.7 s
    (0.5, (0.0, 0.0, 0.0, 0.0), False),
]
LOCUS_RELEASE_S = 5.8  # the stick starts back to centre here (deadman still held)


def track_from_segments(
    segments: Sequence[Segment], rate: float = RATE_HZ, jitter: float = 0.0, seed: int = 0
) -> InputTrack:
    ends = np.cumsum([s[0] for s in segments])
    t = np.arange(0.0, ends[-1] + 0.5 / rate, 1.0 / rate)
    t[-1] = min(t[-1], ends[-1])
    axes = np.zeros((len(t), 4))
    buttons = np.zeros((len(t), N_BUTTONS))
    prev = np.zeros(4)
    start = 0.0
    for (_, ax, dm), end in zip(segments, ends, strict=True):
        sel = (t >= start) & (t < end) if end < ends[-1] else (t >= start)
        w = np.clip((t[sel] - start) / RAMP_S, 0.0, 1.0)[:, None]
        axes[sel] = prev + w * (np.asarray(ax) - prev)
        buttons[sel, DEADMAN] = 1.0 if dm else 0.0
        prev, start = np.asarray(ax, dtype=float), end
    if jitter > 0.0:
        # A hand on a stick: slow wobble (~3 Hz) while the stick is off centre.
        rng = np.random.default_rng(seed)
        k = max(int(rate / 3), 1)
        wobble = np.convolve(rng.standard_normal(len(t) + k), np.ones(k) / np.sqrt(k), "same")
        moving = np.linalg.norm(axes[:, :2], axis=1) > 0.1
        axes[:, 1] += jitter * wobble[: len(t)] * moving
        axes[:, 0] += jitter * np.roll(wobble, k // 2)[: len(t)] * moving
        axes = np.clip(axes, -1.0, 1.0)
    return InputTrack(t=np.round(t, 6), axes=np.round(axes, 6), buttons=buttons)


def long_track(minutes: float = 5.0, seed: int = 1) -> InputTrack:
    """A long random-walk session (for speed measurements): bursts of stick motion."""
    rng = np.random.default_rng(seed)
    segs: list[Segment] = []
    total = 0.0
    while total < minutes * 60.0:
        dur = float(rng.uniform(0.5, 3.0))
        held = bool(rng.random() < 0.7)
        ang = rng.uniform(0, 2 * np.pi)
        mag = rng.uniform(0.2, 1.0) if held else 0.0
        segs.append((dur, (mag * np.cos(ang), mag * np.sin(ang), 0.0, 0.0), held))
        total += dur
    return track_from_segments(segs)


SHIPPED: dict[str, tuple[list[Segment], float]] = {
    "demo-input.csv": (SINGULARITY, 0.0),
    "paper-input.csv": (LOCUS, 0.05),
}


def main() -> None:
    here = Path(__file__).with_name("data")
    for name, (segs, jitter) in SHIPPED.items():
        write_input_csv(here / name, track_from_segments(segs, jitter=jitter))
        print(f"wrote {here / name}")


if __name__ == "__main__":
    main()
