"""A backend's compiled read and write for a Python caller, in a small library of its
own.

Each backend (sim.py, hardware.py) has a `PlantKernel` (plant/base.py), and the control
tick compiles one entry point per kernel (control/tick.py, from the factory's list),
never asking which plant it has.  The same read and write serve a Python caller of
`Plant.read` / `Plant.write` (the I/O-box emulator, the tests) from the backend's
`trep_plant_NAME`, built ahead of time like the tick (server/jit), so no plant process
imports numba; the hardware's packet codec and joint-speed estimate are in its own.
This module knows no backend: each hands it its kernel.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from types import ModuleType
from typing import TYPE_CHECKING, Any

import numpy as np

from server.jit import Exports, build_library, jit
from server.jit.codec import flat_into, size, unflat_py
from server.plant.base import KernelReading, PlantKernel

if TYPE_CHECKING:
    from server.plant.base import Plant


def _entries(k: PlantKernel) -> tuple[Any, Any]:
    make, read, write = k.make, k.read, k.write

    @jit
    def read_into(ka, out) -> None:
        flat_into(read(make(*ka)), out, 0)

    @jit
    def write_from(ka, dq) -> None:
        write(make(*ka), (dq[0], dq[1], dq[2], dq[3], dq[4]))

    return read_into, write_from


def _exports(k: PlantKernel, extra: Callable[[], Exports] | None) -> Exports:
    exports: Exports = {}
    read_into, write_from = _entries(k)
    for ka in k.examples():
        exports.setdefault(f"read_{k.name}", (read_into, []))[1].append(
            (ka, np.zeros(size(KernelReading)))
        )
        exports.setdefault(f"write_{k.name}", (write_from, []))[1].append((ka, np.zeros(5)))
    return exports | (extra() if extra is not None else {})


_libs: dict[str, ModuleType] = {}


def plant_library(k: PlantKernel, extra: Callable[[], Exports] | None = None) -> ModuleType:
    """A backend's own library (its read and write, and `extra`'s entry points): loaded,
    or built now (once per machine and source version)."""
    lib = _libs.get(k.name)
    if lib is None:
        lib = _libs[k.name] = build_library(
            f"trep_plant_{k.name}",
            f"the {k.name} plant's read and write",
            lambda: _exports(k, extra),
        )
    return lib


def read_kernel(plant: Plant, lib: ModuleType) -> KernelReading:
    """One compiled read of the plant, for a Python caller."""
    plant.prepare()
    out = np.empty(size(KernelReading))
    getattr(lib, f"read_{plant.kernel.name}")(plant.kernel_args(), out)
    return unflat_py(out, KernelReading)


def write_kernel(plant: Plant, lib: ModuleType, dq: Sequence[float]) -> None:
    """One compiled write of a command in the plant's joint order, for a Python caller."""
    v = np.asarray(dq, dtype=np.float64)
    slots = v if len(v) == 5 else np.array([v[0], v[1], 0.0, v[2], v[3]])
    getattr(lib, f"write_{plant.kernel.name}")(plant.kernel_args(), slots)
    plant.finish()
