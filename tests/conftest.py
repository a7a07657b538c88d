"""Shared helpers: run a replay in-process and look at its log by column name."""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from pathlib import Path

import pytest

from server.analysis import Log
from server.demo import Segment, track_from_segments
from server.replay import make_config, run_replay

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
