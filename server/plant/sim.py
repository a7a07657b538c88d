"""The sim backend: the TREP MJCF model on MuJoCo, with the sensor models of §2.4.

The physics (an MjModel) is passed in or loaded from the model file, so tests and
researchers can run the same backend on an edited model.  One `write` advances
the physics by exactly one control period, so the same backend serves headless
replay (as fast as it goes) and the real-time loop (which sleeps between ticks).
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from pathlib import Path
from types import ModuleType
from typing import Annotated, Any

import mujoco
import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

from server.errors import PlantError
from server.plant.base import (
    DIAG_FIELDS,
    HOME,
    Plant,
    PlantKernel,
    Reading,
    TrueState,
)
from server.plant.calibration import DEFAULT_CALIBRATION, load_calibration, sensing_between
from server.plant.kernels import plant_library, read_kernel, write_kernel
from server.plant.sensors import (
    ENC_STATE,
    EXACT,
    Sensing,
    SensorParams,
    StrainGauge,
    gauge_sees,
)
from server.plant.sim_kernel import MJ_STEP, sim_kernel, sim_read, sim_write

DEFAULT_MODEL = Path(__file__).with_name("trep.xml")
REDUNDANT_MODEL = Path(__file__).with_name("trep-redundant.xml")  # SPEC §2.6
SHIPPED_MODELS = {"trep": DEFAULT_MODEL, "redundant": REDUNDANT_MODEL}


# Truths to run as the plant while the controllers believe a shipped model (SPEC §14).
TESTBED_LIKE = Path(__file__).with_name("testbed-like.xml")
PLANT_MODELS = {**SHIPPED_MODELS, "testbed-like": TESTBED_LIKE}


def resolve_model(
    name: str, option: str = "--model", shipped: dict[str, Path] = SHIPPED_MODELS
) -> Path:
    """`--model NAME|FILE`: a shipped model's name, or the path of an MJCF file."""
    if name in shipped:
        return shipped[name]
    path = Path(name)
    if path.is_file():
        return path
    raise PlantError(f"{option} {name}: neither a shipped model ({', '.join(shipped)}) nor a file")


def resolve_plant_model(name: str, option: str = "--plant-model") -> Path:
    """A truth for the plant: a shipped model, `testbed-like`, or an MJCF file."""
    return resolve_model(name, option, PLANT_MODELS)


JOINT_NAMES = ("x_b", "q_u1", "q_u2", "q_l1", "q_l2")
JOINT_NAMES_3 = ("x_b", "q_u1", "q_u2", "q_u3", "q_l1", "q_l2")  # a 3-link upper arm
SITE_NAMES = ("u_tip", "l_tip")


def check_truth(belief: Path, truth: Path) -> None:
    """A plant model run under the controllers' model must be the same robot: the same
    joints, actuators and tip sites (its numbers may differ: that is the point)."""
    a, b = load_model(belief), load_model(truth)

    def shape(m: mujoco.MjModel) -> tuple[list[str], list[str], list[str]]:
        return (
            [m.joint(i).name for i in range(m.njnt)],
            [m.actuator(i).name for i in range(m.nu)],
            [m.site(i).name for i in range(m.nsite)],
        )

    if shape(a) != shape(b):
        raise PlantError(
            f"plant model {truth.name} is not the robot of {belief.name}: its joints, "
            f"actuators and sites {shape(b)} differ from {shape(a)}"
        )
    if abs(a.opt.timestep - b.opt.timestep) > 1e-12:
        raise PlantError(
            f"plant model {truth.name} steps at {b.opt.timestep} s, "
            f"{belief.name} at {a.opt.timestep} s: give them one timestep"
        )


def links_of(model: mujoco.MjModel) -> int:
    """The upper arm's links in a TREP model (2, or 3 for the redundant arm)."""
    return 3 if model.njnt == len(JOINT_NAMES_3) else 2


@functools.lru_cache(maxsize=16)
def model_links(path: Path) -> int:
    """The upper arm's links of the model in a file (PlantError if it cannot load)."""
    path = Path(path)
    if not path.is_file():
        raise PlantError(f"model file {path} does not exist")
    return links_of(load_model(path))


def home_of(links_u: int) -> tuple[float, ...]:
    """The home posture in the model's joint order (every arm stretched along +y)."""
    return (*HOME, 0.0, *HOME) if links_u == 3 else (*HOME, *HOME)


Finite = Annotated[float, Field(allow_inf_nan=False)]


class SimConfig(BaseModel):
    """Settings of the sim backend (validated; a bad field is named)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    model_path: Path = DEFAULT_MODEL
    # What the plant really is, when it differs from the controllers' model_path (SPEC
    # §14: the testbed is not its model); None: the plant is model_path.
    plant_model: Path | None = None
    seed: int = 0
    control_dt: Annotated[float, Field(gt=0.0, le=0.1, allow_inf_nan=False)] = 0.001
    # the arms' start in the model's joint order (u1 u2 [u3] l1 l2); None: home
    q0: tuple[Finite, ...] | None = None
    x_b0: Annotated[float, Field(ge=-0.05, le=0.05, allow_inf_nan=False)] = 0.0
    sensor_noise: bool = True
    # The I/O box's true calibration, against the `calibration` the host believes (SPEC
    # §14): the sim's sensors and drives err as such a box would; None: they are exact.
    truth_calibration: Path | None = None
    calibration: Path = DEFAULT_CALIBRATION

    @field_validator("q0")
    @classmethod
    def _arms(cls, v: tuple[float, ...] | None) -> tuple[float, ...] | None:
        if v is not None and len(v) not in (4, 5):
            raise ValueError("q0 is 4 angles (u1 u2 l1 l2), or 5 with a 3-link upper arm")
        return v

    @field_validator("model_path", "plant_model", "truth_calibration", "calibration")
    @classmethod
    def _exists(cls, v: Path | None) -> Path | None:
        if v is not None and not v.is_file():
            raise ValueError(f"file {v} does not exist")
        return v

    def sensing(self) -> Sensing:
        """The sensors' and drives' errors (EXACT without a truth calibration)."""
        if self.truth_calibration is None:
            return EXACT
        truth = load_calibration(self.truth_calibration)
        return sensing_between(truth, load_calibration(self.calibration))

    @property
    def truth_path(self) -> Path:
        """The model the plant runs."""
        return self.plant_model or self.model_path


def load_model(path: Path = DEFAULT_MODEL, *, lock_arms: bool = False) -> mujoco.MjModel:
    """Compile the MJCF file; `lock_arms` welds the arms rigid to the base (no hinges)."""
    try:
        if not lock_arms:
            return mujoco.MjModel.from_xml_path(str(path))
        spec = mujoco.MjSpec.from_file(str(path))
        for act in list(spec.actuators):
            spec.delete(act)
        for joint in list(spec.joints):
            if joint.type == mujoco.mjtJoint.mjJNT_HINGE:
                spec.delete(joint)
        for key in list(spec.keys):
            spec.delete(key)
        return spec.compile()
    except (ValueError, RuntimeError) as exc:  # MuJoCo reports XML errors as ValueError
        detail = " ".join(str(exc).split())  # MuJoCo's message spans lines
        raise PlantError(f"cannot load model file {path}: {detail}") from exc


class SimPlant(Plant):
    """MuJoCo-backed TREP plant."""

    def __init__(
        self,
        config: SimConfig | None = None,
        model: mujoco.MjModel | None = None,
        sensing: Sensing | None = None,
    ):
        """`sensing`: the sensors' and drives' errors where not the config's (a band
        member's, drawn within a fit's intervals: ground/ensemble.py)."""
        self.config = config or SimConfig()
        self._sensing = sensing
        self.model = model if model is not None else load_model(self.config.truth_path)
        self.data = mujoco.MjData(self.model)
        self._nsub = 0
        self._active = False
        self._t_before = 0.0
        self._scratch: SimPlant | None = None

    @property
    def control_dt(self) -> float:
        return self.config.control_dt

    def configure(self) -> None:
        m = self.model
        names = [m.joint(i).name for i in range(m.njnt)]
        if tuple(names) not in (JOINT_NAMES, JOINT_NAMES_3):
            raise PlantError(
                f"model joints must be {JOINT_NAMES} or, with a 3-link upper arm, "
                f"{JOINT_NAMES_3}, in this order; got {names}"
            )
        n = len(names) - 1
        if m.nu != n:
            raise PlantError(f"model must have {n} velocity actuators, one a joint, got {m.nu}")
        for i in range(n):
            if m.actuator_trnid[i, 0] != i + 1:
                raise PlantError(f"actuator {m.actuator(i).name} must drive joint {names[i + 1]}")
        q0 = self.config.q0
        if q0 is not None and len(q0) != n:
            raise PlantError(
                f"sim.q0 has {len(q0)} angles; this model's arms have {n} joints "
                f"({', '.join(names[1:])})"
            )
        self.links_u = links_of(m)
        # dm_control's rule: the control step is a whole number of physics steps.
        ratio = self.config.control_dt / m.opt.timestep
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise PlantError(
                f"control_dt {self.config.control_dt} s is not a whole multiple of the model "
                f"timestep {m.opt.timestep} s"
            )
        self._nsub = round(ratio)
        self.sensors = SensorParams.from_model(m)
        if not self.config.sensor_noise:
            self.sensors = SensorParams(**{**self.sensors.__dict__, "strain_noise_sigma": 0.0})

    def activate(self) -> None:
        if self._nsub == 0:
            self.configure()
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        d.qpos[0] = self.config.x_b0
        d.qpos[1:] = self.config.q0 if self.config.q0 is not None else home_of(self.links_u)
        d.ctrl[:] = 0.0
        mujoco.mj_forward(m, d)
        rng = np.random.default_rng(self.config.seed)
        self.gauge = StrainGauge(self.sensors, self.config.control_dt, rng)
        self._sense = self._sensing or self.config.sensing()
        self.clock = np.zeros(1)  # (the gauge zero's drift runs on it)
        self.gauge.reset(self._seen_x(self.config.x_b0))
        self.enc_state = np.zeros(ENC_STATE)  # the joint-speed estimate starts afresh
        self.fault = np.zeros(2)  # a refused command's FAULT_NONFINITE and joint slot + 1
        self._quantum = self.sensors.encoder_quantum
        self._g4 = tuple(self.gauge.params)
        self._kernel = self._make_kernel()
        self._active = True

    # -- the compiled kernel (SimKernel below): the tick steps MuJoCo by address ------

    def prepare(self, ticks: int = 1) -> None:
        if not self._active:
            raise PlantError("the plant is not active: activate() it first")
        self.gauge.reserve(ticks)  # their noise drawn (in order: the same whatever blocks)
        self._t_before = self.data.time

    def kernel_args(self) -> tuple[Any, ...]:
        """Views into MuJoCo's own arrays (nothing is copied), numbers, the gauge's noise."""
        return (*self._kernel, self.gauge.noise)

    def finish(self, ticks: int = 1) -> None:
        self.check_advanced(self._t_before, ticks)

    def scratch_args(self) -> tuple[Any, ...]:
        s = self._scratch
        if s is None:  # a noiseless twin on the same model
            quiet = self.config.model_copy(update={"sensor_noise": False})
            s = self._scratch = SimPlant(quiet, self.model, self._sensing)
            s.activate()
        elif not abs(s.data.time - s._t_before - self.control_dt) < 0.5 * self.control_dt:
            s.activate()  # it ran itself into trouble (MuJoCo reset it): start afresh
        s.prepare()
        return s.kernel_args()

    def _make_kernel(self) -> tuple[Any, ...]:
        d = self.data
        return (
            MJ_STEP,
            self.model._address,
            d._address,
            self._nsub,
            d.qpos,
            d.qvel,
            d.ctrl,
            self._quantum,
            self._g4,
            self.gauge.state,
            self.enc_state,
            self.config.control_dt,
            self.fault,
            self._sense,
            self.clock,
        )

    # Python callers (the emulator, tests): the same compiled read and write, from the
    # plants' library (plant/kernels.py), with no numba.

    def sensor_state_into(self, out: np.ndarray) -> None:
        out[:ENC_STATE] = self.enc_state
        out[ENC_STATE] = self.gauge.state[0]

    def set_state(
        self,
        x_b: float,
        dx_b: float,
        q: Sequence[float],
        dq: Sequence[float],
        enc_state: np.ndarray | None = None,
        gauge: float | None = None,
    ) -> None:
        """The plant put at a state (a twin's re-sync, SPEC §12; dm_control's
        `set_state`): the base and the joints (joint slots u1 u2 u3 l1 l2), the
        joint-speed estimate's state (None: settled on dq), the gauge's filter (None:
        at rest at x_b); the servos stopped and a latched fault cleared."""
        if not self._active:
            raise PlantError("set_state() before activate()")
        d = self.data
        d.qpos[0], d.qvel[0] = x_b, dx_b
        d.qpos[1:], d.qvel[1:] = self._joints(tuple(q)), self._joints(tuple(dq))
        d.ctrl[:] = 0.0
        mujoco.mj_forward(self.model, d)
        if enc_state is not None:
            self.enc_state[:] = enc_state
        else:
            dt = self.config.control_dt
            self.enc_state[0:5] = [a - v * dt for a, v in zip(q, dq, strict=True)]
            self.enc_state[5:10] = dq
            self.enc_state[10] = 1.0
        self.gauge.reset(self._seen_x(x_b) if gauge is None else gauge)
        self.fault[:] = 0.0

    def _seen_x(self, x_b: float) -> float:
        """The base deflection as the gauge, at rest, reads it (sim_kernel.sim_read)."""
        # (its Python body: a replay without numba stays so, tests/control/test_tick.py)
        return gauge_sees.py_func(self._sense, x_b, float(self.clock[0]))

    def diagnostics(self) -> tuple[float, ...]:
        d = [0.0] * len(DIAG_FIELDS)
        d[0], d[-1] = float(self.fault[0]), float(self.fault[1])
        return tuple(d)

    def clear_faults(self) -> None:
        self.fault[:] = 0.0

    def disturb(self, dx_b: float) -> None:
        self.data.qvel[0] += dx_b  # MuJoCo's own state: the compiled step reads it

    def read(self) -> Reading:
        r = read_kernel(self, sim_library())
        truth = TrueState(r.x_b, r.dx_b, self._joints(r.q_log), self._joints(r.dq_log))
        return Reading(self.data.time, self._joints(r.q), self._joints(r.dq), r.defl, truth)

    def _joints(self, slots: tuple[float, ...]) -> tuple[float, ...]:
        """The joint slots as the model has them (a 2-link upper arm has no u3)."""
        return slots if self.links_u == 3 else (slots[0], slots[1], slots[3], slots[4])

    def write(self, dq_cmd: Sequence[float]) -> None:
        if not self._active:
            raise PlantError("write() before activate()")
        self._t_before = self.data.time
        write_kernel(self, sim_library(), dq_cmd)

    def check_advanced(self, t_before: float, ticks: int = 1) -> None:
        """The clock moved on by `ticks` control periods: MuJoCo resets the state (time
        back to 0) when the accelerations blow up."""
        if not abs(self.data.time - t_before - ticks * self.control_dt) < 0.5 * self.control_dt:
            raise PlantError(
                "simulation diverged and MuJoCo reset it; check the model file "
                "(timestep, gains) and the commands"
            )

    def deactivate(self) -> None:
        self.data.ctrl[:] = 0.0
        self._active = False


# -- the compiled kernel's parts (plant/sim_kernel.py) ----------------------------------


def _examples() -> list[tuple[Any, ...]]:
    """kernel_args of throwaway plants of both shapes (2- and 3-link upper arm)."""
    out = []
    for path in (DEFAULT_MODEL, REDUNDANT_MODEL):
        plant = SimPlant(SimConfig(model_path=path))
        plant.activate()
        plant.prepare()
        out.append(plant.kernel_args())
    return out


SimPlant.kernel = PlantKernel("sim", sim_kernel, sim_read, sim_write, True, _examples)


def sim_library() -> ModuleType:
    """The sim plant's compiled read and write (plant/kernels.py)."""
    return plant_library(SimPlant.kernel)
