"""msgspec's validation errors -> the field path and the message, for every decoder.

msgspec says ``Expected `float`, got `str` - at `$.area[1][0]```; a refusal wants the path
(``area[1][0]``) on its own, and an unknown or missing key folded into it, so the config
loader and the request decoder name the field the same way.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

if TYPE_CHECKING:  # only named here; the planner's FieldError users need no msgspec
    import msgspec

_AT = re.compile(r"^(?P<msg>.*?)(?: - at `\$(?P<path>[^`]*)`)?$", re.S)
_KEYED = re.compile(r"Object (?:contains unknown|missing required) field `(?P<key>[^`]+)`")

ProblemKind = Literal["unknown_field", "missing_field", "out_of_range", "other"]


class FieldError(ValueError):
    """An input refused by name: ``field`` says which one, so the caller can point the user
    at it. The rooms' own error types derive from it, each keeping its own name."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field = field
        self.message = message


class RepeatedKey(FieldError):
    """A JSON object that gives one key twice (:func:`unique_object`); ``field`` is the key."""

    def __init__(self, key: str) -> None:
        super().__init__(key, f"field {key!r} given twice (say it once)")


def unique_object(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    """``json.loads``'s ``object_pairs_hook`` for input refused by name: json and msgspec keep
    the last of a repeated key, so ``"v_max": 8, "v_max": 2`` planned at 2 m/s and
    ``"altitude_m": 8, "altitude_m": 100`` flew at 100 m without a word."""
    obj: dict[str, Any] = {}
    for key, value in pairs:
        if key in obj:
            raise RepeatedKey(key)
        obj[key] = value
    return obj


@dataclass(frozen=True)
class FieldProblem:
    """``at`` is where msgspec stopped (``""``: the document as a whole); ``field`` adds
    the unknown or missing key to it (``limits.u_maxx``)."""

    at: str
    key: str | None
    message: str
    kind: ProblemKind

    @property
    def field(self) -> str:
        return self.at if self.key is None else join_path(self.at, self.key)


def join_path(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


def field_problem(error: msgspec.ValidationError) -> FieldProblem:
    text = str(error)
    match = _AT.match(text)
    message = match.group("msg") if match else text
    path = (match.group("path") or "").lstrip(".") if match else ""
    keyed = _KEYED.match(message)
    if keyed:
        kind: ProblemKind = "unknown_field" if "unknown" in message else "missing_field"
        return FieldProblem(path, keyed.group("key"), message, kind)
    kind = "out_of_range" if message.startswith("Number out of range") else "other"
    return FieldProblem(path, None, message, kind)
