"""Whether runs compared followed the stick: shared by `trep compare`, `trep sweep` and
the console's side-by-side plan, so a stalled method never looks best (SPEC §8.1)."""

from __future__ import annotations

FOLLOWED_FRAC = 0.1  # a tip that travelled under 10 % of the run's longest path stalled


def followed(paths: list[float]) -> list[bool]:
    """Per run, whether its tips went anywhere: under FOLLOWED_FRAC of the longest path
    of the runs compared, a method stalled (a quiet base then means nothing)."""
    longest = max(paths, default=0.0)
    return [p >= FOLLOWED_FRAC * longest and p > 0.0 for p in paths]
