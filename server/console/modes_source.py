"""Where the modes in force came from, for the page and the event log (#35): the
preset they were last set from and each setting changed since (old → new), so a
researcher reading the log can rebuild the session, and the page can say "sc,
modified" instead of "custom"."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from pydantic import BaseModel

from server.overrides import changed


def _at(doc: dict[str, Any], key: str) -> Any:
    for part in key.split("."):
        doc = doc[part]
    return doc


@dataclass
class ModesSource:
    based_on: str | None  # the preset last set (None: modes from elsewhere, a replay's)
    modified: dict[str, list[Any]] = field(default_factory=dict)  # key → [preset's, now]

    def copy(self) -> ModesSource:
        return ModesSource(self.based_on, {k: list(v) for k, v in self.modified.items()})

    def take(self, preset_name: str | None, before: BaseModel, after: BaseModel) -> str:
        """A set from `before` to `after` (`preset_name` set first, if any): what it
        changed, as the event log says it."""
        old, new = before.model_dump(mode="json"), after.model_dump(mode="json")
        diff = {k: (_at(old, k), v) for k, v in changed(new, old).items()}
        if preset_name:
            self.based_on, self.modified = preset_name, {}
        for key, (a, b) in diff.items():
            first = self.modified.get(key, [a])[0]
            if preset_name and key.startswith(("upper.", "lower.")):
                continue  # (the preset's own arm modes)
            if first == b:
                self.modified.pop(key, None)
            else:
                self.modified[key] = [first, b]
        what = ", ".join(
            f"{k} {a} → {b}"
            for k, (a, b) in diff.items()
            if not (preset_name and k.startswith(("upper.", "lower.")))
        )
        if preset_name and not what:
            return f"modes: preset {preset_name}"
        head = f"modes: {preset_name or self.based_on or 'custom'}"
        return f"{head}, modified: {what}" if what else f"{head} (nothing changed)"

    @property
    def name(self) -> str:
        """As the page says it: "sc", "sc, modified", or "custom"."""
        if self.based_on is None:
            return "custom"
        return f"{self.based_on}, modified" if self.modified else self.based_on

    def replaced(self) -> None:
        """Modes from elsewhere (a recording's own mode set)."""
        self.based_on, self.modified = None, {}
