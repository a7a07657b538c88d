"""The backend a configuration names (SPEC §3): the loop asks for a Plant and never
learns which one it got (ros2_control loads its hardware interfaces the same way)."""

from __future__ import annotations

from pathlib import Path

from server.errors import PlantError
from server.plant.base import Plant, PlantKernel
from server.plant.hardware import HardwareConfig, HardwarePlant, hardware_library
from server.plant.sim import SimConfig, SimPlant, model_links, sim_library

PLANTS: dict[str, type[Plant]] = {"sim": SimPlant, "hardware": HardwarePlant}
# Every backend's kernel: the control tick compiles one entry point per kernel.
KERNELS: tuple[PlantKernel, ...] = tuple(p.kernel for p in PLANTS.values())


def command_lag(kind: str) -> int:
    """The backend's ticks from a read to the step its answering command drives."""
    return PLANTS[kind].command_lag_ticks


def plant_libraries() -> None:
    """Every backend's own compiled read and write, loaded (or built) now."""
    sim_library()
    hardware_library()


def make_plant(kind: str, sim: SimConfig, io: str | None, calibration: Path) -> Plant:
    """`sim`, or `hardware` (needs `io`, HOST:PORT of the I/O box); sim's control step
    is the hardware's too."""
    if kind == "sim":
        return SimPlant(sim)
    if kind == "hardware" and io:
        if model_links(sim.model_path) != 2:
            raise PlantError(
                f"the hardware plant drives the TREP testbed's two 2-link arms; the model "
                f"{sim.model_path.name} has a 3-link upper arm, which the I/O box protocol "
                "does not carry (docs/hardware-protocol.md): use --plant sim with it"
            )
        return HardwarePlant(
            HardwareConfig(io=io, calibration=calibration, control_dt=sim.control_dt)
        )
    raise ValueError(f"plant '{kind}' is not available (hardware needs io=HOST:PORT)")
