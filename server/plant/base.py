"""The plant interface (SPEC §3), in the spirit of ros2_control's hardware interface.

A backend is configured, activated, then read and written once per control tick,
and deactivated.  Controllers never see a backend.  Sim and hardware are equals
behind this interface.

Each backend brings its compiled read and write (`PlantKernel`): the control tick
(control/tick.py) runs read → controllers → limits → write in one compiled call
on whatever plant it is given, around the backend's own Python-side work
(`kernel_args` before: the hardware takes in the box's newest status; `kernel_done`
after: the hardware sends the command).  `read`/`write` are the same compiled code
for a Python caller (the I/O-box emulator, the tests).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from typing import Any, ClassVar, NamedTuple

import numpy as np

from server.errors import PlantError
from server.jit import jit

Joints = tuple[float, float, float, float]  # u1 u2 l1 l2
# The joint slots u1 u2 u3 l1 l2 compiled code works in (u3 is 0 on a 2-link upper arm).
Slots = tuple[float, float, float, float, float]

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
    "fault_joint",  # FAULT_NONFINITE: the joint slot (1..5: u1 u2 u3 l1 l2) it came for
)
FAULT_NONE, FAULT_SILENT, FAULT_WATCHDOG, FAULT_BOX, FAULT_NONFINITE = 0, 1, 2, 3, 4
FAULT_NAMES = {
    FAULT_SILENT: "I/O box silent",
    FAULT_WATCHDOG: "I/O box watchdog tripped",
    FAULT_BOX: "I/O box reports a fault",
    FAULT_NONFINITE: "a non-finite joint command (every command zeroed)",
}
SLOT_NAMES = ("u1", "u2", "u3", "l1", "l2")  # the joint slots, as fault_joint counts them


def fault_text(code: int, joint: int) -> str:
    """A plant fault in words, naming the joint where it has one."""
    name = FAULT_NAMES.get(code, "cleared")
    return f"{name}: joint q_{SLOT_NAMES[joint - 1]}" if code == FAULT_NONFINITE and joint else name


NO_DIAGNOSTICS = (0.0,) * len(DIAG_FIELDS)


class KernelReading(NamedTuple):
    """What a plant's compiled read returns, in joint slots."""

    q: Slots  # encoder angles, rad
    dq: Slots  # joint velocities as the plant measures them, rad/s
    defl: float  # strain-gauge base deflection, m
    fault: bool  # a plant fault (FAULT_*): the tick stops the arms and latches it
    x_b: float  # for the log: the truth where the plant has it, else NaN
    dx_b: float
    q_log: Slots
    dq_log: Slots


class PlantKernel(NamedTuple):
    """A backend's compiled read and write, which the control tick compiles in."""

    name: str  # its entry points in the tick's library: tick_<name> (and run_<name>)
    make: Any  # jit: make(*kernel_args) -> the kernel its read and write take
    read: Any  # jit: read(kernel) -> KernelReading
    write: Any  # jit: write(kernel, dq) for a command in joint slots, rad/s
    batch: bool  # many ticks in one call (no Python between ticks): the sim's replays
    examples: Callable[[], list[tuple[Any, ...]]]  # kernel_args of each shape it takes


SENSOR_STATE = 12  # the joint-speed estimate's state (ENC_STATE), the gauge's filter


class Plant(ABC):
    """configure → activate → (read, write)* → deactivate."""

    kernel: ClassVar[PlantKernel]
    # Ticks from a read to the step that its answering write drives: the I/O box applies
    # a command at its next tick, after the status it answered (a recording says so, and
    # identification holds each command against the state it acted on).
    command_lag_ticks: ClassVar[int] = 0
    # What the box said of the step from this tick's reading: the command sent
    # io_cmd_lag ticks before drives it (command_lag_ticks when all is on time; more
    # where the host missed the box's tick, fewer where the box was late).  NaN where no
    # box says (the sim) or no fresh status came this tick (the reading was held).
    io_cmd_lag: float = math.nan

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
        """Send joint-velocity commands rad/s for this tick, in the model's joint order.
        A non-finite one (SPEC §10) zeroes every command and latches FAULT_NONFINITE
        naming the joint, until clear_faults()."""

    @abstractmethod
    def kernel_args(self, ticks: int = 1) -> tuple[Any, ...]:
        """The arguments of `kernel.make` for the next `ticks` ticks (arrays and numbers:
        nothing compiled code takes long to type), after the Python side's own work."""

    def kernel_done(self, ticks: int = 1) -> None:  # noqa: B027 - optional
        """After compiled code has ticked the kernel `ticks` times."""

    @abstractmethod
    def scratch_args(self) -> tuple[Any, ...]:
        """kernel_args of a throwaway twin that touches nothing real: the loop ticks it
        to bring the tick's working set back into the caches before a real tick."""

    @abstractmethod
    def deactivate(self) -> None:
        """Zero the commands and release the plant."""

    def clear_faults(self) -> None:  # noqa: B027 - optional: a sim has no faults to clear
        """After an operator's reset: clear latched faults.  The arm stays where it is
        (the controllers bring it home, control/homing.py)."""

    def disturb(self, dx_b: float) -> None:
        """A kick of the base: its velocity steps by dx_b m/s (a training task's
        disturbance, SPEC §13).  Only a simulated base can be kicked."""
        raise PlantError("this plant's base cannot be kicked: a disturbance needs the sim plant")

    def sensor_state_into(self, out: np.ndarray) -> None:
        """The sensor filters' state (SENSOR_STATE floats; NaN where a backend has no
        such filter) into `out`: with the controllers' state, where a twin starts."""
        out[:] = np.nan

    def beat_error_ns(self, t_start_ns: int) -> int:
        """How late this tick started against the plant's own clock (plant/beat.py),
        ns; 0 for a plant that keeps none (a sim is stepped by the loop's)."""
        return 0

    def diagnostics(self) -> tuple[float, ...]:
        """DIAG_FIELDS, cheap enough to call every tick."""
        return NO_DIAGNOSTICS

    def close(self) -> None:  # noqa: B027 - optional: most backends hold nothing
        """Release what configure() acquired (sockets...)."""


@jit
def first_nonfinite(dq) -> int:
    """The first joint slot whose command is NaN or ±∞ (-1: none): what a plant's
    compiled write refuses before anything reaches an actuator."""
    for i in range(len(dq)):
        if not math.isfinite(dq[i]):
            return i
    return -1
