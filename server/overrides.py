"""`--set key=value` overrides on a validated pydantic config, with clear errors."""

from __future__ import annotations

import itertools
import json
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any, TypeVar

from pydantic import BaseModel, ValidationError

from server.errors import ConfigError, problems

M = TypeVar("M", bound=BaseModel)


def known_keys(model: type[BaseModel] | BaseModel, prefix: str = "") -> list[str]:
    """Every dotted leaf key of a (nested) pydantic model."""
    cls = model if isinstance(model, type) else type(model)
    keys: list[str] = []
    for name, field in cls.model_fields.items():
        ann = field.annotation
        if isinstance(ann, type) and issubclass(ann, BaseModel):
            keys.extend(known_keys(ann, f"{prefix}{name}."))
        else:
            keys.append(f"{prefix}{name}")
    return keys


def leaf_schemas(model: type[BaseModel], skip: tuple[str, ...] = ()) -> dict[str, Any]:
    """The JSON schema of each dotted leaf key of a (nested) pydantic model (its type and
    bounds, as the model validates them; references inlined), `skip` left out."""
    doc = model.model_json_schema()
    defs = doc.get("$defs", {})

    def inline(node: Any) -> Any:
        if isinstance(node, dict):
            if "$ref" in node:
                return inline(defs[node["$ref"].rsplit("/", 1)[1]])
            return {k: inline(v) for k, v in node.items() if k not in ("title", "default")}
        return [inline(v) for v in node] if isinstance(node, list) else node

    out: dict[str, Any] = {}

    def walk(props: dict[str, Any], prefix: str) -> None:
        for name, sub in props.items():
            sub = inline(sub)
            if sub.get("type") == "object" and "properties" in sub:
                walk(sub["properties"], f"{prefix}{name}.")
            elif f"{prefix}{name}" not in skip:
                out[f"{prefix}{name}"] = sub

    walk(doc["properties"], "")
    return out


def _parse_value(text: str) -> Any:
    # JSON first so numbers, booleans and lists come through typed; else a string.
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def changed(doc: dict[str, Any], base: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """The dotted leaf keys of a (nested) document whose values differ from `base`'s."""
    out: dict[str, Any] = {}
    for key, value in doc.items():
        other = base.get(key)
        if isinstance(value, dict) and isinstance(other, dict):
            out |= changed(value, other, f"{prefix}{key}.")
        elif value != other:
            out[f"{prefix}{key}"] = value
    return out


def apply_overrides(config: M, overrides: Iterable[str]) -> M:
    data = config.model_dump()
    keys = set(known_keys(config))
    for item in overrides:
        key, sep, raw = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ConfigError(f"--set expects key=value, got '{item}'")
        if key not in keys:
            raise ConfigError(f"unknown --set key '{key}'; known keys: {', '.join(sorted(keys))}")
        node = data
        *path, leaf = key.split(".")
        for part in path:
            node = node[part]
        node[leaf] = _parse_value(raw.strip())
    try:
        return type(config).model_validate(data)
    except ValidationError as exc:
        if all(not e.get("loc") for e in exc.errors()):  # a combination, not one field
            raise ConfigError(f"not allowed: {problems(exc, whole=None)}") from None
        raise ConfigError(f"invalid setting: {problems(exc)}") from None


@dataclass(frozen=True)
class Grid:
    """A parameter study's grid (`trep sweep --grid KEY=V1,V2,...`): `--set` keys and
    their values, in the order given."""

    keys: tuple[str, ...]
    values: tuple[tuple[str, ...], ...]

    def points(self) -> list[tuple[tuple[str, str], ...]]:
        """Every combination, as (key, value) pairs (one empty point with no grid)."""
        return [
            tuple(zip(self.keys, combo, strict=True)) for combo in itertools.product(*self.values)
        ]


def parse_grid(
    specs: Sequence[str], presets: Sequence[str], make: Callable[[str, list[str]], Any]
) -> Grid:
    """The grid from `KEY=V1,V2,...` specs, each key and value checked by building the
    config of every preset with it (`make(preset, overrides)`, which raises ConfigError):
    a bad one raises ConfigError naming it, before anything runs."""
    keys: list[str] = []
    values: list[tuple[str, ...]] = []
    for spec in specs:
        key, eq, rest = spec.partition("=")
        key = key.strip()
        vals = tuple(v.strip() for v in rest.split(","))
        if not eq or not key or not all(vals):
            raise ConfigError(f"--grid {spec!r}: give KEY=V1,V2,... (no empty value)")
        if key in keys:
            raise ConfigError(f"--grid {key}: the key is given twice")
        if key.startswith("sim.model_path"):
            raise ConfigError(f"--grid {key}: the model is --model, not a grid key")
        if len(set(vals)) != len(vals):
            raise ConfigError(f"--grid {key}: a value is given twice")
        for v in vals:
            for p in presets:
                try:
                    make(p, [f"{key}={v}"])
                except ConfigError as exc:
                    raise ConfigError(f"--grid {key}={v}: {exc}") from None
        keys.append(key)
        values.append(vals)
    return Grid(tuple(keys), tuple(values))
