"""Reading the project's YAML files (cells, parts, problems, materials): safe loading, validation against a
typed schema, and errors that name the file and the key."""

from __future__ import annotations

import difflib
import types
from pathlib import Path
from typing import Annotated, TypeVar, Union, get_args, get_origin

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
    """data checked against a pydantic schema; the first problem (and how many more) as `error`. An unknown
    key comes first, with the closest known key (a misspelt required key is also reported missing: that is
    not counted again)."""
    try:
        return schema.model_validate(data)
    except ValidationError as exc:
        errors = exc.errors()
        unknown = [e for e in errors if e["type"] == "extra_forbidden"]
        first = (unknown or errors)[0]
        cause = first.get("ctx", {}).get("error")
        if isinstance(cause, KeyedError):
            raise error(path, cause.key, cause.problem) from None
        explained = set()
        if unknown:
            known = _known_keys(schema, first["loc"][:-1])
            guess = difflib.get_close_matches(str(first["loc"][-1]), known, n=1)
            problem = f"unknown key {first['loc'][-1]!r}" + (
                f" (did you mean {guess[0]!r}?)" if guess else f" (the keys here: {', '.join(known)})" if known else "")
            explained = {e["loc"][:-1] + (g,) for e in unknown
                         for g in difflib.get_close_matches(str(e["loc"][-1]), _known_keys(schema, e["loc"][:-1]), n=1)}
        else:
            problem = first["msg"].removeprefix("Value error, ")
        others = sum(1 for e in errors if e is not first and not (e["type"] == "missing" and e["loc"] in explained))
        more = f" (and {others} more problem{'s' if others > 1 else ''})" if others else ""
        raise error(path, key_path(first["loc"]), problem + more) from None


def _known_keys(schema: type[BaseModel], loc: tuple) -> list[str]:
    """The keys a schema allows at a location inside it (('groups', 0, 'joints', 1) -> JointSpec's fields);
    [] where the location is not a model's (a free mapping)."""
    kinds = [schema]
    for part in loc:
        kinds = [inner for kind in kinds for member in _members(kind) for inner in _inside(member, part)]
    return sorted({name for kind in kinds for member in _members(kind)
                   if isinstance(member, type) and issubclass(member, BaseModel) for name in member.model_fields})


def _members(kind) -> list:
    """The types an annotation stands for: Optional, Union and Annotated unwrapped."""
    origin = get_origin(kind)
    if origin is Annotated:
        return _members(get_args(kind)[0])
    if origin in (Union, types.UnionType):
        return [member for arg in get_args(kind) for member in _members(arg)]
    return [kind]


def _inside(kind, part) -> list:
    """The type of entry `part` (a key or an index) of a value of type `kind`."""
    if isinstance(kind, type) and issubclass(kind, BaseModel):
        if part in kind.model_fields:
            return [kind.model_fields[part].annotation]
        return [kind] if part == kind.__name__ else []  # (pydantic names the member of a union it tried)
    origin, args = get_origin(kind), get_args(kind)
    if origin in (list, set, frozenset) and args:
        return [args[0]]
    if origin is tuple and args:
        return [args[0] if args[-1] is Ellipsis or not isinstance(part, int) or part >= len(args) else args[part]]
    if origin is dict and len(args) == 2:
        return [args[1]]
    return []
