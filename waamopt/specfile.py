"""Reading the project's YAML files (cells, parts, problems, materials): safe loading, validation against a
typed schema, and errors that name the file and the key."""

from __future__ import annotations

from pathlib import Path
from typing import TypeVar

import yaml
from pydantic import BaseModel, ConfigDict, ValidationError

from .errors import SpecFileError

Schema = TypeVar("Schema", bound=BaseModel)


class StrictModel(BaseModel):
    """The base of every file schema: unknown keys are errors, values are frozen, and no number may be NaN or
    infinite (a comparison with NaN is false, so a range check alone lets it through)."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class KeyedError(ValueError):
    """Raised inside a schema validator that knows the exact key (pydantic would report the parent)."""

    def __init__(self, key: str, problem: str):
        super().__init__(problem)
        self.key, self.problem = key, problem


def key_path(loc: tuple) -> str:
    """A pydantic error location as a key path: ('groups', 0, 'axis') -> 'groups[0].axis'."""
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out or "<top level>"


def read_mapping(path: Path, error: type[SpecFileError] = SpecFileError) -> dict:
    """The YAML mapping in a file (safe loading only); `error` names the file and where it broke."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise error(path, "<file>", f"cannot read: {exc.strerror or exc}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}" if mark else "<yaml>"
        raise error(path, where, f"not valid YAML: {getattr(exc, 'problem', None) or exc}") from None
    if not isinstance(data, dict):
        raise error(path, "<top level>", "expected a mapping of keys")
    return data


def validate(schema: type[Schema], data: dict, path: Path, error: type[SpecFileError] = SpecFileError) -> Schema:
    """data checked against a pydantic schema; the first problem (and how many more) as `error`."""
    try:
        return schema.model_validate(data)
    except ValidationError as exc:
        first = exc.errors()[0]
        cause = first.get("ctx", {}).get("error")
        if isinstance(cause, KeyedError):
            raise error(path, cause.key, cause.problem) from None
        more = f" (and {exc.error_count() - 1} more problems)" if exc.error_count() > 1 else ""
        raise error(path, key_path(first["loc"]), first["msg"].removeprefix("Value error, ") + more) from None
