"""Typed recipe options: a recipe's schema is a dataclass of type-hinted fields (a Hydra structured config),
and :func:`check_options` refuses a composed config that does not fit it, naming the field.

Two layers, both driven by the schema, neither by one ``if`` per field:

- the types: OmegaConf merges the composed config into ``OmegaConf.structured(schema)`` (an int field refuses
  ``1.5``, a list field ``0.9``, a nested node an unknown key), then a strict pass refuses what OmegaConf
  would convert (``keep_failures=no`` is the string ``'no'``, not ``false``; ``steps='3'`` is not an int);
- the ranges: each field's metadata (:func:`option`) carries a predicate and the expected form
  (:func:`positive_int`, :func:`count`, :func:`positive_float`, :func:`non_negative_float`, :func:`one_of`, ...).

Every refusal is :func:`~recast_rl.core.validation.require`'s ``ValueError``:
``<dotted.field>=<value> is invalid: expected <form>``, the field as the command line spells it. Fields whose
content stays open (env config nodes, ``*_overrides`` mappings) are typed ``Any`` or ``dict[str, Any]``.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from collections.abc import Callable, Sequence
from typing import Any

from omegaconf import MISSING, DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from recast_rl.core.validation import is_count, is_finite_number, is_positive_float, is_positive_int, require

#: field metadata keys: the range predicate and the expected form it checks
CHECK = "check"
EXPECTED = "expected"
#: the value OmegaConf gives a required option (``???``) that the command line did not set
MISSING_VALUE = "???"


def option(default: Any = MISSING, *, check: Callable[[Any], bool] | None = None, expected: str | None = None,
           factory: Callable[[], Any] | None = None) -> Any:
    """A schema field: ``default`` (``MISSING``: the YAML gives it), a range ``check`` and its ``expected`` form."""
    metadata = {CHECK: check, EXPECTED: expected}
    if factory is not None:
        return dataclasses.field(default_factory=factory, metadata=metadata)
    return dataclasses.field(default=default, metadata=metadata)


def _meaning(text: str, meaning: str) -> str:
    return f"{text} ({meaning})" if meaning else text


def positive_int(meaning: str = "", default: Any = MISSING) -> Any:
    """An ``int`` >= 1."""
    return option(default, check=is_positive_int, expected=_meaning("an int >= 1", meaning))


def count(meaning: str = "", default: Any = MISSING) -> Any:
    """An ``int`` >= 0."""
    return option(default, check=is_count, expected=_meaning("an int >= 0", meaning))


def positive_float(meaning: str = "", default: Any = MISSING) -> Any:
    """A finite number > 0."""
    return option(default, check=is_positive_float, expected=_meaning("a finite float > 0", meaning))


def non_negative_float(meaning: str = "", default: Any = MISSING) -> Any:
    """A finite number >= 0."""
    return option(default, check=lambda v: is_finite_number(v) and v >= 0,
                  expected=_meaning("a finite float >= 0", meaning))


def unit_interval(meaning: str = "", *, closed: bool = False) -> Any:
    """A finite number in [0, 1) (``closed``: [0, 1])."""
    upper = "1]" if closed else "1)"
    return option(check=lambda v: is_finite_number(v) and v >= 0 and (v <= 1 if closed else v < 1),
                  expected=_meaning(f"a finite float in [0, {upper}", meaning))


def one_of(choices: Sequence[Any], meaning: str = "", default: Any = MISSING) -> Any:
    """One of ``choices``."""
    allowed = tuple(choices)
    return option(default, check=lambda v: v in allowed, expected=_meaning(f"one of {list(allowed)}", meaning))


def list_of(choices: Sequence[Any], meaning: str = "") -> Any:
    """A non-empty list of items each one of ``choices``."""
    allowed = tuple(choices)
    return option(check=lambda v: isinstance(v, list) and bool(v) and all(c in allowed for c in v),
                  expected=_meaning(f"a non-empty list of {list(allowed)}", meaning))


def described(meaning: str) -> Any:
    """A field only its type checks, with the form it expects spelled out."""
    return option(expected=meaning)


def _optional(hint: Any) -> tuple[Any, bool]:
    """``(inner type, nullable)`` of ``X | None`` / ``Optional[X]``."""
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        if len(args) == 1 and len(typing.get_args(hint)) == 2:
            return args[0], True
    return hint, False


def type_form(hint: Any) -> str:
    """How the form of a type hint reads in a message (``int | None`` -> ``an int or null``)."""
    inner, nullable = _optional(hint)
    origin = typing.get_origin(inner) or inner
    if dataclasses.is_dataclass(inner):
        form = f"a mapping of the fields {[f.name for f in dataclasses.fields(inner)]}"
    else:
        form = {bool: "true or false", int: "an int", float: "a number", str: "a string", list: "a list",
                dict: "a mapping"}.get(origin, "any value")
    return f"{form} or null" if nullable else form


def _type_fits(hint: Any, value: Any) -> bool:
    """Whether ``value`` (plain Python, as the command line's grammar parsed it) has the type ``hint`` names."""
    inner, nullable = _optional(hint)
    if value is None:
        return nullable or inner is Any
    origin = typing.get_origin(inner) or inner
    if inner is Any:
        return True
    if dataclasses.is_dataclass(inner) or origin is dict:
        return isinstance(value, dict)
    if origin is list:
        return isinstance(value, list)
    if origin is bool:
        return isinstance(value, bool)
    if origin is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if origin is float:
        return isinstance(value, int | float) and not isinstance(value, bool)
    if origin is str:
        return isinstance(value, str)
    return True


def _field_at(schema: type, path: str) -> tuple[Any, dataclasses.Field | None]:
    """The type hint and dataclass field at the dotted ``path`` of ``schema`` (``Any``, None past an open node)."""
    hint: Any = schema
    found: dataclasses.Field | None = None
    for part in path.split("."):
        inner, _ = _optional(hint)
        if dataclasses.is_dataclass(inner):
            fields = {f.name: f for f in dataclasses.fields(inner)}
            if part not in fields:
                return Any, None
            found = fields[part]
            hint = typing.get_type_hints(inner)[part]
        elif typing.get_origin(inner) in (dict, list):
            hint, found = typing.get_args(inner)[-1], None
        else:
            return Any, None
    return hint, found


def expected_form(schema: type, path: str) -> str:
    """The form the field at ``path`` expects: its metadata's words, else its type's."""
    hint, found = _field_at(schema, path)
    words = found.metadata.get(EXPECTED) if found is not None else None
    form = words or type_form(hint)
    _, nullable = _optional(hint)
    return f"{form} or null" if words and nullable and " or null" not in words else form


def _value_at(container: Any, path: str) -> Any:
    for part in path.split("."):
        if isinstance(container, dict) and part in container:
            container = container[part]
        elif isinstance(container, list) and part.isdigit() and int(part) < len(container):
            container = container[int(part)]
        else:
            return None
    return container


def _default(f: dataclasses.Field) -> Any:
    """The value of a field its config leaves out: its default, else ``???`` (required)."""
    if f.default is not dataclasses.MISSING and f.default is not MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return MISSING_VALUE


def _check(schema: type, values: dict[str, Any], prefix: str = "") -> None:
    """The strict type and range pass over every field of ``schema`` (nested schemas and mappings of them)."""
    hints = typing.get_type_hints(schema)
    for f in dataclasses.fields(schema):
        name, value, hint = f"{prefix}{f.name}", values[f.name] if f.name in values else _default(f), hints[f.name]
        form = expected_form(schema, f.name)
        require(not (isinstance(value, str) and value == MISSING_VALUE), name, MISSING_VALUE,
                f"{form} (a required option: give {name}=...)")
        require(_type_fits(hint, value), name, value, form)
        inner, nullable = _optional(hint)
        if value is None and nullable:
            continue
        check = f.metadata.get(CHECK)
        if check is not None:
            require(check(value), name, value, form)
        if dataclasses.is_dataclass(inner):
            _check(inner, value, f"{name}.")
        elif typing.get_origin(inner) is dict:
            item = typing.get_args(inner)[-1]
            for key, entry in value.items():
                if dataclasses.is_dataclass(item):
                    require(isinstance(entry, dict), f"{name}.{key}", entry, type_form(item))
                    _check(item, entry, f"{name}.{key}.")
                else:
                    require(_type_fits(item, entry), f"{name}.{key}", entry, type_form(item))


def check_options(cfg: DictConfig, schema: type) -> None:
    """Refuse ``cfg`` (a composed recipe config, ``hydra`` node removed) unless every field fits ``schema``.

    OmegaConf's own type errors (merging into ``OmegaConf.structured(schema)``) are turned into the
    project's message here, the one place; then the strict types and the fields' ranges."""
    values = OmegaConf.to_container(cfg, resolve=True)
    values.pop("hydra", None)
    try:
        OmegaConf.merge(OmegaConf.structured(schema), values)
    except OmegaConfBaseException as e:
        path = str(getattr(e, "full_key", None) or getattr(e, "key", None) or "")
        found = _field_at(schema, path)[1] if path else None
        parent = path.rpartition(".")[0]
        known, _ = _optional(_field_at(schema, parent)[0] if parent else schema)
        if found is None and dataclasses.is_dataclass(known):  # a key the schema does not have
            names = [f.name for f in dataclasses.fields(known)]
            require(False, path, _value_at(values, path), f"one of the options {names} (no option "
                    f"{path.rpartition('.')[2]!r} {'in ' + parent if parent else 'here'})")
        require(False, path, _value_at(values, path), expected_form(schema, path))
    _check(schema, values)
