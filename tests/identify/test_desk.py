"""The calibration desk (SPEC §14) against a host of its own: the excitation's preset is
the arm's (the redundant arm's teleoperation without reactionless motion), and a busy
host refuses the start with its reason, moving nothing."""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Any

import pytest

from server.errors import ConfigError
from server.identify.desk import CalibrationDesk


class _Host:
    def __init__(self, links_u: int, busy: str | None = None) -> None:
        self.links_u, self.busy = links_u, busy
        self.runs: list[tuple[str, dict[str, Any]]] = []

    def calibration_busy(self) -> str | None:
        return self.busy

    def run_excitation(self, track: Any, preset: str, overrides: dict[str, Any]) -> Any:
        self.runs.append((preset, overrides))
        return type("P", (), {"active": False, "state": "stopped", "position": 0, "duration": 1})

    def split(self, source: str, **meta: Any) -> tuple[str, str]:
        return "old", "new"

    def recordings_root(self) -> Path:
        return Path(".")

    def believed(self) -> tuple[Path, Path]:
        return Path("m.xml"), Path("c.toml")

    def use_model(self, model: Path, calibration: Path) -> None:
        raise AssertionError("not used here")

    def event(self, kind: str, text: str, level: Any = "info", **data: Any) -> None:
        pass


@pytest.mark.parametrize(("links_u", "preset"), [(2, "sc"), (3, "redundant-free")])
def test_the_excitation_runs_in_the_arms_own_preset(links_u, preset):
    async def go() -> _Host:
        host = _Host(links_u)
        desk = CalibrationDesk(host, 60.0)
        desk.start()
        await asyncio.sleep(0.3)  # (its player ended at once: the run counts as cut short)
        assert desk.state == "failed" and "kept" in desk.reason
        return host

    host = asyncio.run(go())
    assert [p for p, _ in host.runs] == [preset]
    assert host.runs[0][1]["lower.role"] == "teleop"


def test_a_busy_host_refuses_the_start_with_its_reason():
    async def go() -> None:
        host = _Host(3, "someone is driving: let go of the deadman")
        desk = CalibrationDesk(host, 60.0)
        with pytest.raises(ConfigError, match="no calibration now: someone is driving"):
            desk.start()
        assert host.runs == [] and desk.state == "idle"

    asyncio.run(go())
