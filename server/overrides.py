"""`--set key=value` overrides on a validated pydantic config, with clear errors."""

from __future__ import annotations

import json
from collections.abc import Iterable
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


def _parse_value(text: str) -> Any:
    # JSON first so numbers, booleans and lists come through typed; else a string.
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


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
