"""Training tasks (SPEC §13): TOML files, shipped in `server/training/tasks/` and in an
instructor's folder (`trep serve --tasks DIR`).  One pydantic declaration checks a
file field by field; a bad file is refused with the file and the field named.

Kinds: `reach` (targets in order, each held `dwell_s`), `quiet-transport` (the same
with |x_b| kept under `base_bound_m` throughout), `singularity` (reach the first
target, pass through the stretched posture `passes` times, reach the last, with no
stall and no sign mismatch held past `grace_s`), `damp` (the task kicks the base; quiet it under
`base_bound_m` for `dwell_s`), `dual` (targets of both arms held together, by step).
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from server.control.config import ControlConfig
from server.control.modes import preset as preset_modes
from server.errors import ConfigError, TrepError, problems
from server.overrides import apply_overrides

SHIPPED = Path(__file__).with_name("tasks")
Kind = Literal["reach", "quiet-transport", "singularity", "damp", "dual"]
KINDS: tuple[str, ...] = Kind.__args__  # type: ignore[attr-defined]
MODEL_LINKS = {"trep": 2, "redundant": 3}  # a task's model, by its upper arm's links
# the reach of each arm (m): the 2-link arms 0.2, the redundant upper arm 0.3
REACH = {("trep", "u"): 0.2, ("trep", "l"): 0.2, ("redundant", "u"): 0.3, ("redundant", "l"): 0.2}
NAME_RE = r"^[a-z0-9][a-z0-9-]{0,39}$"
TEXT_RE = r"^[^\x00-\x1f\x7f]*$"
Metres = Annotated[float, Field(ge=-0.5, le=0.5, allow_inf_nan=False)]


class TaskError(TrepError):
    """A task file cannot be read or is not a valid task; the message names the file
    and the field."""


class Target(BaseModel):
    """A disc in the arm's base frame (relative to its shoulder, SPEC §8.2)."""

    model_config = ConfigDict(extra="forbid", strict=True)

    x: Metres
    y: Metres
    r: Annotated[float, Field(gt=0.0, le=0.05, allow_inf_nan=False)] = 0.01
    arm: Literal["u", "l"] = "u"
    step: Annotated[int, Field(ge=0, le=100)] | None = None  # targets held together


class Task(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)

    name: Annotated[str, Field(pattern=NAME_RE)]
    kind: Kind
    description: Annotated[str, Field(min_length=1, max_length=400, pattern=TEXT_RE)]
    model: Literal["trep", "redundant"] = "trep"
    preset: str
    preset_locked: bool = True
    set: list[Annotated[str, Field(max_length=80)]] = Field(default_factory=list, max_length=20)
    link_delay_s: Annotated[float, Field(ge=0.0, le=10.0, allow_inf_nan=False)] = 0.0
    time_limit_s: Annotated[float, Field(gt=0.0, le=600.0, allow_inf_nan=False)]
    par_time_s: Annotated[float, Field(gt=0.0, le=600.0, allow_inf_nan=False)] | None = None
    dwell_s: Annotated[float, Field(ge=0.0, le=10.0, allow_inf_nan=False)] = 0.5
    targets: list[Target] = Field(default_factory=list, max_length=50)
    base_bound_m: Annotated[float, Field(gt=0.0, le=0.01, allow_inf_nan=False)] | None = None
    disturbance_m: Annotated[float, Field(gt=0.0, le=0.01, allow_inf_nan=False)] | None = None
    passes: Annotated[int, Field(ge=0, le=10)] = 0
    # a singularity task fails on a stall or a sign mismatch held longer than this: the
    # latched σ reverses the tip as the arm passes, and the operator must let go (§4.1)
    grace_s: Annotated[float, Field(ge=0.0, le=5.0, allow_inf_nan=False)] = 0.3
    base_ref_m: Annotated[float, Field(gt=0.0, le=0.01, allow_inf_nan=False)] = 1e-3
    jerk_ref: Annotated[float, Field(gt=0.0, le=1e4, allow_inf_nan=False)] = 5.0

    @model_validator(mode="after")
    def _kind(self) -> Task:
        k = self.kind
        if k != "damp" and not self.targets:
            raise ValueError(f"targets: a '{k}' task needs at least one target")
        if k in ("quiet-transport", "damp") and self.base_bound_m is None:
            raise ValueError(f"base_bound_m: a '{k}' task needs the bound on |x_b|")
        if k == "damp":
            if self.disturbance_m is None:
                raise ValueError("disturbance_m: a 'damp' task needs its kick's amplitude")
            if self.base_bound_m >= self.disturbance_m:  # type: ignore[operator]
                raise ValueError(
                    "base_bound_m: must be below disturbance_m (else the base "
                    "is quiet from the start)"
                )
        elif self.disturbance_m is not None:
            raise ValueError(f"disturbance_m: only a 'damp' task kicks the base, not '{k}'")
        if k == "singularity":
            if self.passes < 1:
                raise ValueError("passes: a 'singularity' task needs at least one pass")
            if len(self.targets) < 2:
                raise ValueError("targets: a 'singularity' task needs a first and a last target")
            if any(t.arm != "u" for t in self.targets):
                raise ValueError("targets: a 'singularity' task is for the upper arm")
        arms = {t.arm for t in self.targets}
        if k == "dual" and arms != {"u", "l"}:
            raise ValueError("targets: a 'dual' task needs targets of both arms ('u' and 'l')")
        steps = [t.step for t in self.targets]
        if k == "dual":
            if any(s is None for s in steps):
                raise ValueError("targets: every target of a 'dual' task names its step")
            if steps != sorted(steps) or sorted(set(steps)) != list(range(max(steps) + 1)):  # type: ignore[type-var, arg-type]
                raise ValueError("targets: steps go 0, 1, 2... in order")
        elif any(s is not None for s in steps):
            raise ValueError(f"targets: only a 'dual' task groups targets in steps, not '{k}'")
        for i, t in enumerate(self.targets):
            reach = REACH[(self.model, t.arm)]
            if math.hypot(t.x, t.y) > reach:
                raise ValueError(
                    f"targets[{i}]: ({t.x}, {t.y}) is out of the {t.arm} arm's "
                    f"reach ({reach} m) on model '{self.model}'"
                )
        if self.par_time_s is not None and self.par_time_s >= self.time_limit_s:
            raise ValueError("par_time_s: must be below time_limit_s")
        self.config()  # the preset and settings: valid for the model, or refused here
        return self

    @property
    def links_u(self) -> int:
        return MODEL_LINKS[self.model]

    @property
    def par_s(self) -> float:
        """The time that scores full marks for time."""
        return self.par_time_s if self.par_time_s is not None else 0.3 * self.time_limit_s

    def config(self) -> ControlConfig:
        """The modes the attempt runs under: the preset, then the task's settings."""
        try:
            base = ControlConfig(links_u=self.links_u, **preset_modes(self.preset, self.links_u))
            return apply_overrides(base, self.set)
        except ConfigError as exc:
            raise ValueError(f"preset/set: {exc}") from None

    def overrides(self) -> dict[str, Any]:
        """config() as dotted settings on top of whatever modes are in force (all of
        them: an attempt runs under the task's modes alone, whoever drove before)."""
        out: dict[str, Any] = {}

        def walk(d: dict[str, Any], prefix: str) -> None:
            for k, v in d.items():
                if isinstance(v, dict):
                    walk(v, f"{prefix}{k}.")
                elif f"{prefix}{k}" != "links_u":
                    out[f"{prefix}{k}"] = v

        walk(self.config().model_dump(mode="json"), "")
        return out

    def kick_velocity(self, model: Any) -> float:
        """The base's velocity step (m/s) that sets off a free vibration of
        `disturbance_m` on a MuJoCo model: A·ω with ω = √(K_b/H_b)."""
        k_b = float(model.jnt_stiffness[0])
        h_b = float(sum(model.body_mass[1:]))
        return float(self.disturbance_m or 0.0) * math.sqrt(k_b / h_b)

    def steps(self) -> list[list[int]]:
        """The targets' indices by step: one each, or a dual task's groups."""
        if self.kind != "dual":
            return [[i] for i in range(len(self.targets))]
        out: list[list[int]] = []
        for i, t in enumerate(self.targets):
            if t.step == len(out):
                out.append([])
            out[-1].append(i)
        return out

    def summary(self) -> dict[str, Any]:
        """The list entry of GET /api/training/tasks."""
        return {
            "name": self.name,
            "kind": self.kind,
            "description": self.description,
            "model": self.model,
            "preset": self.preset,
            "preset_locked": self.preset_locked,
            "link_delay_s": self.link_delay_s,
            "time_limit_s": self.time_limit_s,
            "targets": [t.model_dump(exclude={"step"}) for t in self.targets],
        }


def load_task(path: Path) -> Task:
    try:
        with path.open("rb") as fh:
            data = tomllib.load(fh)
    except OSError as exc:
        raise TaskError(f"{path}: cannot read it: {exc.strerror}") from None
    except tomllib.TOMLDecodeError as exc:
        raise TaskError(f"{path}: not TOML: {exc}") from None
    return task_from(data, str(path))


def task_from(data: Any, where: str) -> Task:
    """A task from its parsed document (a recording's copy included)."""
    try:
        return Task.model_validate(data)
    except ValidationError as exc:
        raise TaskError(f"{where}: {problems(exc, whole=None)}") from None


def load_tasks(extra: Path | None = None) -> dict[str, Task]:
    """The shipped tasks, then an instructor's folder's (*.toml); a name used twice
    is refused."""
    folders = [SHIPPED] + ([extra] if extra is not None else [])
    tasks: dict[str, Task] = {}
    where: dict[str, Path] = {}
    for folder in folders:
        if not folder.is_dir():
            raise TaskError(f"--tasks {folder}: not a folder of task files (*.toml)")
        for path in sorted(folder.glob("*.toml")):
            task = load_task(path)
            if task.name in tasks:
                raise TaskError(
                    f"{path}: name: '{task.name}' is also the name of the task "
                    f"in {where[task.name]}; task names are unique"
                )
            tasks[task.name], where[task.name] = task, path
    return tasks
