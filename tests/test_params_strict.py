"""Parameter values must have the schema's JSON type: nothing is guessed, every refusal
names the parameter and what was given, and nothing applies."""

from __future__ import annotations

from typing import Any

import pytest

from carctl import params as P

REFUSED: list[tuple[str, Any, str]] = [
    ("max_speed", True, "valid number, not true"),
    ("max_speed", "5", "valid number, not a string"),
    ("max_speed", None, "valid number, not null"),
    ("max_speed", [5.0], "valid number, not a list"),
    ("use_voxel", "yes", "valid boolean, not a string"),
    ("use_voxel", 1, "valid boolean, not an integer"),
    ("use_voxel", 0.0, "valid boolean"),
    ("sor_neighbours", 3.0, "valid integer, not a number with a fraction"),
    ("sor_neighbours", True, "valid integer, not true"),
    ("sor_neighbours", "3", "valid integer"),
    ("target_method", 1.0, "numbered choices, not a number with a fraction"),
    ("target_method", "1", "numbered choices, not a string"),
    ("target_method", False, "not true/false"),
    ("driver", 5, "'wf5'"),
]


@pytest.mark.parametrize(("name", "value", "why"), REFUSED)
def test_wrong_json_types_are_refused(name: str, value: Any, why: str) -> None:
    store = P.ParamStore()
    with pytest.raises(P.ParamError) as err:
        store.update({"pid_p": 2.0, name: value})
    assert name in str(err.value) and why in str(err.value), str(err.value)
    assert "\n" not in str(err.value)
    assert store.current == P.LiveParams()  # all or nothing: pid_p not applied either


def test_the_right_types_are_taken_as_they_are() -> None:
    store = P.ParamStore()
    store.update({"max_speed": 5, "use_voxel": True, "sor_neighbours": 12, "target_method": 2})
    wf = store.current.wall_following
    assert wf.max_speed == 5.0 and type(wf.max_speed) is float  # a JSON integer is a number
    assert wf.use_voxel is True and wf.target_method == 2
    assert store.current.boxing.sor_neighbours == 12


@pytest.mark.parametrize(
    "name", ["max_speed\n", "Max_Speed", "../x", "max speed", "a" * 200, "wall_following.", ""]
)
def test_odd_names_are_refused_quoted_and_short(name: str) -> None:
    with pytest.raises(P.ParamError) as err:
        P.ParamStore().update({name: 1.0})
    text = str(err.value)
    assert "not a parameter name" in text and "\n" not in text and len(text) < 160


def test_the_command_line_is_held_to_the_same_types() -> None:
    """`--set max_speed=true` and `--set use_voxel=yes` no longer slip through."""
    store = P.ParamStore()
    for text in ("max_speed=true", "use_voxel=yes", "use_voxel=1"):
        name, _, value = text.partition("=")
        with pytest.raises(P.ParamError):
            store.update({name: P.parse_value(value)}, "--set")
    store.update({"max_speed": P.parse_value("4.5"), "use_voxel": P.parse_value("true")})
    assert store.current.wall_following.max_speed == 4.5
