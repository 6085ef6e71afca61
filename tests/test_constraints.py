"""The declarative constraints' checker: what each annotated-types bound asks, in words."""

from typing import Annotated, Literal

import annotated_types as at
import pytest

from modqn.constraints import (
    INT32_MAX,
    ConfigError,
    Count,
    Priority,
    Seed,
    check_value,
    parse_module_sources,
)


@pytest.mark.parametrize(
    ("hint", "value", "message"),
    [
        (Count, 0, "x: must be positive, got 0"),
        (Count, 2**31, f"x: must be at most {INT32_MAX} (an int32 in the compiled program), got"),
        (Count, 2.0, "x: must be an integer, got 2.0"),
        (Count, True, "x: must be an integer, got True"),
        (Seed, -1, "x: must lie in [0, 2**32) (a key's seed is a uint32), got -1"),
        (Priority, 1e39, "x: must be at most 1e+30 (q_sigma is summed in float32), got 1e+39"),
        (Priority, float("nan"), "x: must be non-negative, got nan"),
        (Annotated[float, at.Interval(gt=0, le=1)], 0.0, "x: must lie in (0, 1], got 0.0"),
        (Annotated[float, at.Gt(2)], 2.0, "x: must be greater than 2, got 2.0"),
        (Annotated[int, at.Lt(3)], 3, "x: must be less than 3, got 3"),
        (Annotated[int, at.Ge(5)], 4, "x: must be at least 5, got 4"),
        (Annotated[float, at.Predicate(lambda v: v != 1)], 1.0, "x: must satisfy <lambda>, got"),
        (Annotated[str, at.MinLen(1)], "", "x: must not be empty, got ''"),
        (Literal["a", "b", "c"], "d", "x: must be a, b or c, got 'd'"),
        (Literal["a"], "d", "x: must be a, got 'd'"),
        (bool, 0, "x: must be true or false, got 0"),
        (float, "1", "x: must be a number, got '1'"),
        (str, 1, "x: must be a string, got 1"),
        (tuple[Count, ...], "ab", "x: must be a list, got 'ab'"),
        (tuple[Count, ...], [1, 0], "x[1]: must be positive, got 0"),
        (Count | None, -3, "x: must be positive, got -3"),
        (dict[str, Count], {"a": 0}, "x['a']: must be positive, got 0"),
    ],
)
def test_a_broken_constraint_is_said_with_the_name_and_the_value(hint, value, message):
    with pytest.raises(ConfigError) as error:
        check_value(hint, value, "x")
    assert str(error.value).startswith(message)


def test_values_that_hold_come_back_lists_as_tuples():
    assert check_value(Count, INT32_MAX, "x") == INT32_MAX
    assert check_value(Seed, 2**32 - 1, "x") == 2**32 - 1
    assert check_value(Count | None, None, "x") is None
    assert check_value(tuple[Count, ...], [1, 2], "x") == (1, 2)
    assert check_value(Annotated[float, at.Interval(gt=0, le=1)], 1, "x") == 1


def test_module_sources_from_items_or_a_mapping():
    assert parse_module_sources(("ca=runs/a", " fc = runs/b "), "f") == {
        "ca": "runs/a",
        "fc": "runs/b",
    }
    assert parse_module_sources({"ca": "runs/a"}, "f", ("ca", "fc")) == {"ca": "runs/a"}
    with pytest.raises(ConfigError, match="f: unknown objective 'xx', use ca, fc"):
        parse_module_sources({"xx": "runs/a"}, "f", ("ca", "fc"))
    with pytest.raises(ConfigError, match="f: expected OBJECTIVE=RUN_DIR, got '=runs/a'"):
        parse_module_sources(("=runs/a",), "f")
