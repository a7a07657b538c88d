"""The backend a configuration names (SPEC §3): the loop asks for a Plant and never
learns which one it got (ros2_control loads its hardware interfaces the same way)."""

from __future__ import annotations

from pathlib import Path

from server.plant.base import Plant
from server.plant.hardware import HardwareConfig, HardwarePlant
from server.plant.sim import SimConfig, SimPlant


def make_plant(kind: str, sim: SimConfig, io: str | None, calibration: Path) -> Plant:
    """`sim`, or `hardware` (needs `io`, HOST:PORT of the I/O box); sim's control step
    is the hardware's too."""
    if kind == "sim":
        return SimPlant(sim)
    if kind == "hardware" and io:
        return HardwarePlant(
            HardwareConfig(io=io, calibration=calibration, control_dt=sim.control_dt)
        )
    raise ValueError(f"plant '{kind}' is not available (hardware needs io=HOST:PORT)")
