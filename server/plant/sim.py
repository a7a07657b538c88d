"""The sim backend: the TREP MJCF model on MuJoCo, with the sensor models of §2.4.

The physics (an MjModel) is passed in or loaded from the model file, so tests and
researchers can run the same backend on an edited model.  One `write` advances
the physics by exactly one control period, so the same backend serves headless
replay (as fast as it goes) and the real-time loop (which sleeps between ticks).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Annotated

import mujoco
import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

from server.errors import PlantError
from server.plant.base import HOME, Plant, Reading, TrueState
from server.plant.sensors import SensorParams, StrainGauge

DEFAULT_MODEL = Path(__file__).with_name("trep.xml")
JOINT_NAMES = ("x_b", "q_u1", "q_u2", "q_l1", "q_l2")
SITE_NAMES = ("u_tip", "l_tip")

Finite = Annotated[float, Field(allow_inf_nan=False)]


class SimConfig(BaseModel):
    """Settings of the sim backend (validated; a bad field is named)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    model_path: Path = DEFAULT_MODEL
    seed: int = 0
    control_dt: Annotated[float, Field(gt=0.0, le=0.1, allow_inf_nan=False)] = 0.001
    q0: tuple[Finite, Finite, Finite, Finite] = (*HOME, *HOME)
    x_b0: Annotated[float, Field(ge=-0.05, le=0.05, allow_inf_nan=False)] = 0.0
    sensor_noise: bool = True

    @field_validator("model_path")
    @classmethod
    def _exists(cls, v: Path) -> Path:
        if not v.is_file():
            raise ValueError(f"model file {v} does not exist")
        return v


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

    def __init__(self, config: SimConfig | None = None, model: mujoco.MjModel | None = None):
        self.config = config or SimConfig()
        self.model = model if model is not None else load_model(self.config.model_path)
        self.data = mujoco.MjData(self.model)
        self._nsub = 0
        self._active = False

    @property
    def control_dt(self) -> float:
        return self.config.control_dt

    def configure(self) -> None:
        m = self.model
        names = [m.joint(i).name for i in range(m.njnt)]
        if tuple(names) != JOINT_NAMES:
            raise PlantError(f"model joints must be {JOINT_NAMES} in this order, got {names}")
        if m.nu != 4:
            raise PlantError(f"model must have 4 velocity actuators, got {m.nu}")
        for i in range(4):
            if m.actuator_trnid[i, 0] != i + 1:
                raise PlantError(f"actuator {m.actuator(i).name} must drive joint {names[i + 1]}")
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
        d.qpos[1:5] = self.config.q0
        d.ctrl[:] = 0.0
        mujoco.mj_forward(m, d)
        self._quantum = self.sensors.encoder_quantum
        rng = np.random.default_rng(self.config.seed)
        self._gauge = StrainGauge(self.sensors, self.config.control_dt, rng)
        self._gauge.reset(self.config.x_b0)
        self._qpos = d.qpos  # views, reused every tick
        self._qvel = d.qvel
        self._ctrl = d.ctrl
        self._active = True

    def read(self) -> Reading:
        x_b, q1, q2, q3, q4 = self._qpos.tolist()
        dx_b, v1, v2, v3, v4 = self._qvel.tolist()
        k = self._quantum  # encoders: whole counts (Encoders.measure, unrolled)
        q_meas = (round(q1 / k) * k, round(q2 / k) * k, round(q3 / k) * k, round(q4 / k) * k)
        dq = (v1, v2, v3, v4)
        return Reading(
            self.data.time,
            q_meas,
            dq,
            self._gauge.measure(x_b),
            TrueState(x_b, dx_b, (q1, q2, q3, q4), dq),
        )

    def write(self, dq_cmd: Sequence[float]) -> None:
        if not self._active:
            raise PlantError("write() before activate()")
        ctrl = self._ctrl
        ctrl[0], ctrl[1], ctrl[2], ctrl[3] = dq_cmd  # cheaper than slice-assigning a tuple
        t_before = self.data.time
        mujoco.mj_step(self.model, self.data, self._nsub)
        # MuJoCo resets the state (time back to 0) when the accelerations blow up.
        if not self.data.time > t_before:
            raise PlantError(
                "simulation diverged and MuJoCo reset it; check the model file "
                "(timestep, gains) and the commands"
            )

    def deactivate(self) -> None:
        self.data.ctrl[:] = 0.0
        self._active = False
