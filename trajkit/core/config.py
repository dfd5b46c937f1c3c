"""The one typed config check, for pipeline specs, zoo configs, training and stage settings.

Every settings class (a dataclass or a pydantic model) is validated by pydantic v2 in strict JSON semantics, which
match TOML's types: a string is never read as a number, a float never as an int (an int is a valid float), arrays
fill lists and tuples, and an unknown key is refused. A problem is one `TrajkitError` line naming the file, the
section and the key, e.g. `pipelines/sdd.toml: [stages] max_gap_s: expected a number, got '0.5'`.
pydantic rather than a hand-written validator: its field-level error locations and strict types are exactly what
a user's mistake must be told with, and the settings stay plain dataclasses.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from functools import cache
from typing import Any, TypeVar

from pydantic import ConfigDict, TypeAdapter, ValidationError, create_model

from trajkit.core.errors import TrajkitError

T = TypeVar("T")

STRICT = ConfigDict(extra="forbid")
"""The pydantic config of every settings class: unknown keys are errors (set as `__pydantic_config__` on a
dataclass, or `model_config` on a pydantic model)."""

_MESSAGES = {
    "int_type": "expected an integer",
    "int_from_float": "expected an integer",
    "float_type": "expected a number",
    "bool_type": "expected true or false",
    "string_type": "expected a string",
    "list_type": "expected an array",
    "tuple_type": "expected an array",
    "dict_type": "expected a table",
    "model_type": "expected a table",
    "dataclass_type": "expected a table",
    "missing": "missing required key",
    "missing_argument": "missing required key",
    "extra_forbidden": "unknown key",
    "unexpected_keyword_argument": "unknown key",
    "too_short": "too few values",
    "too_long": "too many values",
}


@cache
def _adapter(cls: Any) -> TypeAdapter:
    return TypeAdapter(cls)


def _jsonable(data: Any) -> Any:
    """TOML/JSON-like data with tuples as lists (what a spec file can hold)."""
    if isinstance(data, Mapping):
        return {str(k): _jsonable(v) for k, v in data.items()}
    if isinstance(data, list | tuple):
        return [_jsonable(v) for v in data]
    return data


def describe(e: ValidationError, known: list[str] | None = None) -> str:
    """The first problem of a pydantic ValidationError as `key: what is wrong, got VALUE` (and how many more)."""
    errs = e.errors(include_url=False)
    first = errs[0]
    loc = ".".join(str(p) for p in first["loc"]) or "(top level)"
    kind = first["type"]
    what = _MESSAGES.get(kind, first["msg"][:1].lower() + first["msg"][1:])  # else pydantic's own words
    if kind == "value_error":  # a validator's own message
        msg = first["msg"].removeprefix("Value error, ")
        text = f"{loc}: {msg}" if first["loc"] else msg
    elif kind in ("missing", "missing_argument"):
        text = f"{loc}: {what}"
    elif kind in ("extra_forbidden", "unexpected_keyword_argument"):
        text = f"{loc}: {what}" + (f"; known: {', '.join(known)}" if known else "")
    else:
        text = f"{loc}: {what}, got {first.get('input')!r}"
    if len(errs) > 1:
        text += f" (and {len(errs) - 1} more problem{'s' if len(errs) > 2 else ''})"
    return text


def parse(cls: type[T], data: Mapping[str, Any] | None, source: str, section: str | None = None) -> T:
    """An instance of the settings class `cls` from `data`, checked; a problem is a TrajkitError naming `source`
    (the file, or what the settings are of) and `section` (a TOML table, e.g. "stages")."""
    if data is not None and not isinstance(data, Mapping):
        where = f" [{section}]" if section else ""
        raise TrajkitError(f"{source}:{where} expected a table, got {data!r}")
    try:
        return _adapter(cls).validate_json(json.dumps(_jsonable(data or {})), strict=True)
    except ValidationError as e:
        where = f"[{section}] " if section else ""
        raise TrajkitError(f"{source}: {where}{describe(e, known_keys(cls))}") from None


def known_keys(cls: Any) -> list[str]:
    """The keys a settings class accepts, sorted."""
    fields = getattr(cls, "__dataclass_fields__", None) or getattr(cls, "model_fields", None) or {}
    return sorted(k for k in fields if not k.startswith("_"))


def _type_of(value: Any) -> Any:
    """The config type a default value stands for (bool before int: a bool is an int in Python)."""
    if isinstance(value, bool):
        return bool
    if isinstance(value, int):
        return int
    if isinstance(value, float):
        return float
    if isinstance(value, str):
        return str
    if isinstance(value, list | tuple):
        inner = {_type_of(v) for v in value}
        return list[inner.pop()] if len(inner) == 1 else list[Any]
    if value is None:
        return Any
    return type(value)


@cache
def _defaults_model(name: str, items: tuple[tuple[str, str], ...], types: tuple[tuple[str, Any], ...]) -> Any:
    defaults = {k: json.loads(v) for k, v in items}
    given = dict(types)
    fields = {k: (given.get(k, _type_of(v)), v) for k, v in defaults.items()}
    return create_model(f"{name}_config", __config__=STRICT, **fields)


def check_against_defaults(name: str, defaults: Mapping[str, Any], config: Mapping[str, Any] | None,
                           source: str, section: str | None = None,
                           types: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """`defaults` updated by `config`, each key typed like its default (a model's hyper-parameters: an int default
    takes ints, a float default numbers, a list default arrays) or as `types` says where a default cannot (an empty
    list); a problem is a TrajkitError naming `source`."""
    items = tuple((k, json.dumps(_jsonable(v))) for k, v in defaults.items())
    model = _defaults_model(name, items, tuple(sorted((types or {}).items())))
    checked = parse(model, config or {}, source, section)
    given = set(config or {})
    return {k: (getattr(checked, k) if k in given else defaults[k]) for k in defaults}


def toml_text(sections: Mapping[str, Mapping[str, Any]]) -> str:
    """Config sections (flat tables of strings, numbers, booleans and lists, as a zoo config holds) as TOML text:
    how a bench or a test writes a variant of a zoo config for `trajkit train --config`."""
    lines = []
    for name, table in sections.items():
        lines.append(f"[{name}]")
        lines += [f"{k} = {str(v).lower() if isinstance(v, bool) else json.dumps(v)}" for k, v in table.items()]
    return "\n".join(lines) + "\n"
