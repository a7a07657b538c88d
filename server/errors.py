"""One exception root for everything the product raises on purpose, and the one way a
validation error is put into words."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from pydantic import ValidationError


class TrepError(Exception):
    """Base of every error the console reports to a user (bad input, bad config...)."""


class ConfigError(TrepError):
    """A setting, preset or mode combination is invalid; the message names it."""


class InputFileError(TrepError):
    """An operator-input file is malformed; the message names the row and column."""


class PlantError(TrepError):
    """The plant backend cannot be configured or has faulted."""


def error_list(exc: ValidationError, most: int | None = None) -> list[dict[str, Any]]:
    """The errors of a pydantic ValidationError, where and what only: never the input,
    which may be huge, binary, or a secret."""
    return [
        {"loc": list(e.get("loc", ())), "msg": _plain(e.get("msg", "")), "type": e.get("type", "")}
        for e in exc.errors()[:most]
    ]


def problems(
    exc: ValidationError, *, drop: int = 0, most: int | None = None, whole: str | None = "settings"
) -> str:
    """'field: what is wrong; ...' for a message to a person.  `drop` leaves out the
    leading parts of each location (a wrapper's field); `whole` names an error of the
    object as a whole (a validator across fields); None says the message alone."""
    parts = []
    for e in error_list(exc, most):
        where = ".".join(str(p) for p in e["loc"][drop:]) or whole
        parts.append(f"{where}: {e['msg']}" if where else e["msg"])
    return "; ".join(parts)


def _plain(msg: str) -> str:
    # pydantic prefixes what our validators raise with its own words
    return msg.removeprefix("Value error, ")
