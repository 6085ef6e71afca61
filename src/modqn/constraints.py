"""Declarative field constraints: `Annotated` types with annotated-types bounds, one checker."""

from __future__ import annotations

import dataclasses
import functools
import math
import numbers
import types
import typing
from collections.abc import Mapping
from typing import Annotated, Any, Literal, get_args, get_origin

import annotated_types as at


class ConfigError(ValueError):
    """A configuration value is invalid; the message names the field."""


def require(ok: bool, field_name: str, message: str) -> None:
    """Raise a ConfigError `field_name: message` unless `ok`: the cross-field checks."""
    if not ok:
        raise ConfigError(f"{field_name}: {message}")


INT32_MAX = 2**31 - 1
"""Step counts, periods and sizes reach jitted code as int32."""
SEED_LIMIT = 2**32
"""Seeds (training's and the evaluation's) lie in [0, SEED_LIMIT): a key's seed is a uint32."""
MAX_PRIORITY = 1e30
"""The largest priority: q_sigma sums p_i d_i scale(q_i) in float32 (at most 3.4e38)."""

_BOUND_TEXT = {SEED_LIMIT: "2**32"}
_BOUND_REASON = {
    INT32_MAX: "an int32 in the compiled program",
    SEED_LIMIT: "a key's seed is a uint32",
    MAX_PRIORITY: "q_sigma is summed in float32",
}

Finite = at.Predicate(math.isfinite)
"""Neither NaN nor infinite (a bound alone refuses NaN, whose comparisons are false, not inf)."""

Count = Annotated[int, at.Gt(0), at.Le(INT32_MAX)]
"""A positive int32: steps, periods, sizes, episodes."""
Index = Annotated[int, at.Ge(0), at.Le(INT32_MAX)]
"""A non-negative int32."""
Seed = Annotated[int, at.Interval(ge=0, lt=SEED_LIMIT)]
"""A PRNG key's seed."""
PositiveFloat = Annotated[float, Finite, at.Gt(0)]
NonNegativeFloat = Annotated[float, Finite, at.Ge(0)]
FiniteFloat = Annotated[float, Finite]
Probability = Annotated[float, at.Interval(ge=0, le=1)]
Priority = Annotated[float, at.Ge(0), at.Le(MAX_PRIORITY)]
"""One objective's weight p_i: finite (a larger one is inf in float32, and inf * 0 is NaN)."""


def _bound(value) -> str:
    return _BOUND_TEXT.get(value, f"{value:g}" if isinstance(value, float) else str(value))


def _interval(c: at.Interval) -> str:
    low = f"[{_bound(c.ge)}" if c.ge is not None else f"({_bound(c.gt)}"
    high = f"{_bound(c.le)}]" if c.le is not None else f"{_bound(c.lt)})"
    return f"must lie in {low}, {high}"


def _holds(c, value) -> bool:
    if isinstance(c, at.Interval):
        return all(_holds(part, value) for part in c)
    if isinstance(c, at.Gt):
        return value > c.gt
    if isinstance(c, at.Ge):
        return value >= c.ge
    if isinstance(c, at.Lt):
        return value < c.lt
    if isinstance(c, at.Le):
        return value <= c.le
    if isinstance(c, at.Predicate):
        return bool(c.func(value))
    if isinstance(c, at.MinLen):
        return len(value) >= c.min_length
    raise TypeError(f"no check for the constraint {c!r}")


def _phrase(c) -> str:
    """What constraint `c` asks, in words, with the reason for a bound that has one."""
    if isinstance(c, at.Interval):
        text = _interval(c)
        bounds = (c.ge, c.gt, c.le, c.lt)
    elif isinstance(c, at.Predicate):
        name = getattr(c.func, "__name__", repr(c.func))
        return "must be finite" if c.func is math.isfinite else f"must satisfy {name}"
    elif isinstance(c, at.MinLen):
        return "must not be empty" if c.min_length == 1 else f"needs {c.min_length} items or more"
    else:
        (bound,) = dataclasses.astuple(c)
        bounds = (bound,)
        if bound == 0 and isinstance(c, at.Gt | at.Ge):
            text = "must be positive" if isinstance(c, at.Gt) else "must be non-negative"
        else:
            words = {at.Gt: "greater than", at.Ge: "at least", at.Lt: "less than", at.Le: "at most"}
            text = f"must be {words[type(c)]} {_bound(bound)}"
    reasons = [_BOUND_REASON[b] for b in bounds if b is not None and b in _BOUND_REASON]
    return text + "".join(f" ({r})" for r in reasons)


def _choices(options: tuple) -> str:
    names = [str(o) for o in options]
    return names[0] if len(names) == 1 else f"{', '.join(names[:-1])} or {names[-1]}"


def check_value(hint: Any, value: Any, name: str) -> Any:
    """`value` checked against the type `hint` (with its `Annotated` constraints), or a
    ConfigError naming `name` and the value. Returns the value, lists made tuples where the
    hint is a tuple."""
    constraints: tuple = ()
    if get_origin(hint) is Annotated:
        hint, *extra = get_args(hint)
        constraints = tuple(extra)
    origin = get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        options = get_args(hint)
        if value is None and type(None) in options:
            return None
        (hint,) = [o for o in options if o is not type(None)]
        return check_value(Annotated[(hint, *constraints)] if constraints else hint, value, name)
    if origin is Literal:
        require(value in get_args(hint), name, f"must be {_choices(get_args(hint))}, got {value!r}")
    elif hint is bool:
        require(isinstance(value, bool), name, f"must be true or false, got {value!r}")
    elif hint is int:
        ok = isinstance(value, numbers.Integral) and not isinstance(value, bool)
        require(ok, name, f"must be an integer, got {value!r}")
    elif hint is float:
        ok = isinstance(value, numbers.Real) and not isinstance(value, bool)
        require(ok, name, f"must be a number, got {value!r}")
    elif hint is str:
        require(isinstance(value, str), name, f"must be a string, got {value!r}")
    elif origin is tuple:
        require(isinstance(value, tuple | list), name, f"must be a list, got {value!r}")
        (item, _) = get_args(hint)
        value = tuple(check_value(item, v, f"{name}[{i}]") for i, v in enumerate(value))
    elif origin is dict:
        require(isinstance(value, dict), name, f"must be a mapping, got {value!r}")
        key_hint, value_hint = get_args(hint)
        value = {
            check_value(key_hint, k, f"{name} key"): check_value(value_hint, v, f"{name}[{k!r}]")
            for k, v in value.items()
        }
    for c in constraints:
        if isinstance(c, at.BaseMetadata | at.GroupedMetadata):
            require(_holds(c, value), name, f"{_phrase(c)}, got {value!r}")
    return value


@functools.cache
def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls, include_extras=True)


def check_fields(section: Any, prefix: str = "") -> None:
    """Check every field of the dataclass `section` against its annotated type; a failure is a
    ConfigError naming `prefix.field` and the value. Lists given for tuple fields become
    tuples (JSON has no tuples)."""
    hints = _hints(type(section))
    for f in dataclasses.fields(section):
        value = getattr(section, f.name)
        checked = check_value(hints[f.name], value, f"{prefix}.{f.name}" if prefix else f.name)
        if checked is not value:
            object.__setattr__(section, f.name, checked)


def check_count(value: int, field_name: str, minimum: int = 1) -> int:
    """An integer count (`minimum` 1) or index (`minimum` 0) given by the user: an int32."""
    if minimum not in (0, 1):
        raise ValueError(f"minimum: 0 or 1, got {minimum}")
    return check_value(Count if minimum else Index, value, field_name)


def check_probability(value: float, field_name: str) -> float:
    """A probability in [0, 1] given by the user."""
    return check_value(Probability, value, field_name)


def check_priorities(
    priorities, field_name: str = "priorities", objectives: tuple[str, ...] | None = None
) -> tuple[float, ...]:
    """Validate one priority vector: one `Priority` per objective (of the environment's
    `objectives`, when given)."""
    try:
        values = tuple(float(p) for p in priorities)
    except (TypeError, ValueError) as error:
        raise ConfigError(f"{field_name}: expected numbers, got {priorities!r}") from error
    require(len(values) > 0, field_name, "expected one weight per objective, got none")
    if objectives is not None:
        require(
            len(values) == len(objectives),
            field_name,
            f"expected {len(objectives)} weights ({', '.join(objectives)}), got "
            f"{len(values)}: {values}",
        )
    return tuple(check_value(Priority, p, field_name) for p in values)


def check_objectives(
    names, field_name: str, objectives: tuple[str, ...] | None = None
) -> tuple[str, ...]:
    """Validate objective names, each at most once; with the environment's `objectives`, each
    one of them, returned in objective order."""
    require(not isinstance(names, str), field_name, f"expected objectives, got {names!r}")
    names = tuple(str(n) for n in names)
    require(len(set(names)) == len(names), field_name, f"an objective is repeated: {names}")
    if objectives is None:
        return names
    for name in names:
        require(
            name in objectives,
            field_name,
            f"unknown objective {name!r}, use {', '.join(objectives)}",
        )
    return tuple(sorted(names, key=objectives.index))


def parse_module_sources(
    sources, field_name: str, objectives: tuple[str, ...] | None = None
) -> dict[str, str]:
    """{objective: run folder}, from a mapping or from OBJECTIVE=RUN_DIR items (the command
    line's syntax): one run folder per objective module; with the environment's `objectives`,
    each objective one of them."""
    if isinstance(sources, Mapping):
        items = [f"{k}={v}" for k, v in sources.items()]
    else:
        require(
            not isinstance(sources, str),
            field_name,
            f"expected OBJECTIVE=RUN_DIR items, got {sources!r}",
        )
        items = [str(item) for item in sources]
    pairs = []
    for item in items:
        objective, sep, path = (part.strip() for part in item.partition("="))
        require(
            bool(objective and sep and path),
            field_name,
            f"expected OBJECTIVE=RUN_DIR, got {item!r}",
        )
        pairs.append((objective, path))
    check_objectives([objective for objective, _ in pairs], field_name, objectives)
    return dict(pairs)
