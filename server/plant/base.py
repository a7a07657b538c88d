"""The plant interface (SPEC §3), in the spirit of ros2_control's hardware interface.

A backend is configured, activated, then read and written once per control tick,
and deactivated.  Controllers never see a backend: the loop reads a `Reading`,
hands its measured fields to the controllers and writes their joint-velocity
command back.  Sim and hardware are equals behind this interface.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Sequence
from typing import NamedTuple

Joints = tuple[float, float, float, float]  # u1 u2 l1 l2

# Home posture of each arm (SPEC §2.1): along +y, stretched (kinematically singular).
HOME = (math.pi / 2, 0.0)


class TrueState(NamedTuple):
    """Ground truth, for the log only (a hardware backend has none)."""

    x_b: float
    dx_b: float
    q: Joints
    dq: Joints


class Reading(NamedTuple):
    """What the sensors report at one tick: all a controller may use."""

    t: float  # plant time, s
    q: Joints  # encoder angles, rad
    dq: Joints  # joint velocities as the plant reports them, rad/s
    defl: float  # strain-gauge base deflection, m
    truth: TrueState | None = None


# Link and fault figures every backend reports (a sim has no link: all zero).
DIAG_FIELDS = (
    "plant_fault",  # FAULT_* code; 0 = none.  Cleared only by an operator reset
    "io_lost",  # status packets that never came (sequence gaps)
    "io_late",  # ticks with no fresh status (the last reading was held)
    "io_dup",  # duplicated status packets
    "io_ooo",  # status packets that came out of order (older than one already used)
    "io_bad",  # malformed or foreign datagrams, ignored
    "io_silent_ms",  # time since the last valid status
)
FAULT_NONE, FAULT_SILENT, FAULT_WATCHDOG, FAULT_BOX = 0, 1, 2, 3
FAULT_NAMES = {
    FAULT_SILENT: "I/O box silent",
    FAULT_WATCHDOG: "I/O box watchdog tripped",
    FAULT_BOX: "I/O box reports a fault",
}
NO_DIAGNOSTICS = (0.0,) * len(DIAG_FIELDS)


class Plant(ABC):
    """configure → activate → (read, write)* → deactivate."""

    @property
    @abstractmethod
    def control_dt(self) -> float:
        """The control period this backend was configured for, s."""

    @abstractmethod
    def configure(self) -> None:
        """Check parameters and prepare; raises PlantError with what to fix."""

    @abstractmethod
    def activate(self) -> None:
        """Start from the configured initial state; commands are zero."""

    @abstractmethod
    def read(self) -> Reading:
        """The state at the start of the current tick."""

    @abstractmethod
    def write(self, dq_cmd: Sequence[float]) -> None:
        """Send joint-velocity commands (4,) rad/s for this tick."""

    @abstractmethod
    def deactivate(self) -> None:
        """Zero the commands and release the plant."""

    def clear_faults(self) -> None:  # noqa: B027 - optional: a sim has no faults to clear
        """After an operator's reset: clear latched faults.  The arm stays where it is
        (the controllers bring it home, control/homing.py)."""

    def diagnostics(self) -> tuple[float, ...]:
        """DIAG_FIELDS, cheap enough to call every tick."""
        return NO_DIAGNOSTICS

    def close(self) -> None:  # noqa: B027 - optional: most backends hold nothing
        """Release what configure() acquired (sockets...)."""
