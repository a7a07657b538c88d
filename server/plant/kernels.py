"""Every backend's compiled read and write, and the plants' own small library.

`KERNELS` names each backend's `PlantKernel` (plant/base.py): the control tick
(control/tick.py) compiles one entry point per kernel from it, never asking which
plant it has.  The same read and write serve a Python caller of `Plant.read` /
`Plant.write` (the I/O-box emulator, the tests) from `trep_plant`, built ahead of
time like the tick (server/jit), so no plant process imports numba; the hardware's
packet codec and joint-speed estimate are in it too (`take_status`).
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from types import ModuleType
from typing import TYPE_CHECKING, Any

import numpy as np

from server.jit import Exports, build_library, jit
from server.jit.codec import flat_into, size, unflat_py
from server.plant.base import KernelReading, PlantKernel

if TYPE_CHECKING:
    from server.plant.base import Plant

LIBRARY = "trep_plant"


@functools.cache
def kernels() -> tuple[PlantKernel, ...]:
    """Every backend's kernel (imported here, not at the top: the backends use this
    module's read_kernel and write_kernel)."""
    from server.plant.hardware import HardwarePlant
    from server.plant.sim import SimPlant

    return (SimPlant.kernel, HardwarePlant.kernel)


def _entries(k: PlantKernel) -> tuple[Any, Any]:
    make, read, write = k.make, k.read, k.write

    @jit
    def read_into(ka, out) -> None:
        flat_into(read(make(*ka)), out, 0)

    @jit
    def write_from(ka, dq) -> None:
        write(make(*ka), (dq[0], dq[1], dq[2], dq[3], dq[4]))

    return read_into, write_from


def _exports() -> Exports:
    from server.plant.hardware import library_exports

    exports: Exports = {}
    for k in kernels():
        read_into, write_from = _entries(k)
        for ka in k.examples():
            exports.setdefault(f"read_{k.name}", (read_into, []))[1].append(
                (ka, np.zeros(size(KernelReading)))
            )
            exports.setdefault(f"write_{k.name}", (write_from, []))[1].append((ka, np.zeros(5)))
    return exports | library_exports()


_lib: ModuleType | None = None


def library() -> ModuleType:
    """The plants' library: loaded, or built now (once per machine and source version)."""
    global _lib
    if _lib is None:
        _lib = build_library(LIBRARY, "the plants' read and write", _exports)
    return _lib


def read_kernel(plant: Plant) -> KernelReading:
    """One compiled read of the plant, for a Python caller."""
    plant.prepare()
    out = np.empty(size(KernelReading))
    getattr(library(), f"read_{plant.kernel.name}")(plant.kernel_args(), out)
    return unflat_py(out, KernelReading)


def write_kernel(plant: Plant, dq: Sequence[float]) -> None:
    """One compiled write of a command in the plant's joint order, for a Python caller."""
    v = np.asarray(dq, dtype=np.float64)
    slots = v if len(v) == 5 else np.array([v[0], v[1], 0.0, v[2], v[3]])
    getattr(library(), f"write_{plant.kernel.name}")(plant.kernel_args(), slots)
    plant.finish()
