"""The search space comes from the live-parameter schema: ranges, steps, choices, log
scales and groups; unknown names are refused with the reason (exit 2)."""

from __future__ import annotations

import math

import pytest

from carctl.cli import main
from carctl.errors import UsageError
from carctl.params import GROUPS, LiveParams, ParamStore, schema
from carctl.tune.space import (
    DRIVER_DEFAULTS,
    Dimension,
    Kind,
    SpaceRequest,
    build_space,
    changes,
    defaults,
    parse_range,
)


def _by_key(req: SpaceRequest) -> dict[str, Dimension]:
    return {d.key: d for d in build_space(req)}


def test_numeric_ranges_and_steps_come_from_the_schema() -> None:
    space = _by_key(SpaceRequest("wf5", names=("max_speed", "sor_neighbours")))
    speed = space["wall_following.max_speed"]
    entry = next(e for e in schema() if e["name"] == "max_speed")
    assert speed.kind is Kind.FLOAT
    assert (speed.low, speed.high, speed.step) == (entry["min"], entry["max"], entry["step"])
    assert speed.default == 9.0
    n = space["boxing.sor_neighbours"]
    assert n.kind is Kind.INT and (n.low, n.high, n.step) == (1, 50, 1)


def test_choices_and_booleans_are_categorical() -> None:
    space = _by_key(SpaceRequest("wf5", names=("target_method", "use_voxel")))
    assert space["wall_following.target_method"].choices == (0, 1, 2)
    assert space["wall_following.use_voxel"].choices == (False, True)


def test_the_pid_gains_are_searched_on_a_log_scale_from_one_step_above_zero() -> None:
    d = _by_key(SpaceRequest("wf5", names=("pid_d",)))["wall_following.pid_d"]
    assert d.log and d.step is None
    assert d.low == pytest.approx(0.001) and d.high == 10.0
    assert d.low <= d.default <= d.high
    assert not _by_key(SpaceRequest("wf5", names=("max_speed",)))["wall_following.max_speed"].log


def test_a_group_brings_all_its_parameters_but_never_the_driver() -> None:
    keys = set(_by_key(SpaceRequest("wf5", groups=("wf2", "general"))))
    assert {f"wf2.{n}" for n in GROUPS["wf2"].model_fields} <= keys
    assert "general.dynamic_friction" in keys and "general.driver" not in keys


def test_every_known_driver_has_a_default_space_of_valid_names() -> None:
    for driver, names in DRIVER_DEFAULTS.items():
        space = build_space(SpaceRequest(driver))
        assert [d.key for d in space] == [n for n in _schema_order() if n in names]


def _schema_order() -> list[str]:
    return [f"{e['group']}.{e['name']}" for e in schema()]


def test_a_narrowed_range_snaps_to_the_step_grid_through_the_default() -> None:
    d = _by_key(SpaceRequest("wf5", names=("max_speed",), ranges={"max_speed": (6.04, 14.0)}))
    speed = d["wall_following.max_speed"]
    assert speed.low == pytest.approx(6.1) and speed.high == pytest.approx(14.0)
    assert math.isclose((speed.default - speed.low) / 0.1, round((speed.default - speed.low) / 0.1))


@pytest.mark.parametrize(
    ("req", "reason"),
    [
        (SpaceRequest("wf5", names=("max_sped",)), "unknown parameter"),
        (SpaceRequest("wf5", names=("pid_p",)), None),  # fine: not ambiguous
        (SpaceRequest("wf5", groups=("walls",)), "unknown group"),
        (SpaceRequest("wf5", names=("driver",)), "--driver"),
        (SpaceRequest("wf5", groups=("wf2",), names=("max_speed",)), "not both"),
        (SpaceRequest("wf5", names=("max_speed",), ranges={"max_speed": (10, 14)}), "default"),
        (SpaceRequest("wf5", names=("max_speed",), ranges={"max_speed": (1, 99)}), "<="),
        (SpaceRequest("wf5", names=("max_speed",), ranges={"min_speed": (1, 2)}), "not in"),
        (SpaceRequest("race"), "no default search space"),
    ],
)
def test_bad_requests_are_refused_with_the_reason(req: SpaceRequest, reason: str | None) -> None:
    if reason is None:
        build_space(req)
        return
    with pytest.raises(UsageError, match=reason):
        build_space(req)


def test_parse_range() -> None:
    assert parse_range("max_speed=6:14") == ("max_speed", (6.0, 14.0))
    for bad in ("max_speed", "max_speed=6", "=1:2", "max_speed=a:b"):
        with pytest.raises(UsageError, match="NAME=LOW:HIGH"):
            parse_range(bad)


def test_defaults_and_sampled_values_are_valid_parameter_changes() -> None:
    space = build_space(SpaceRequest("wf5"))
    first = defaults(space)
    store = ParamStore()
    store.update(changes(space, first))
    assert store.current == LiveParams()
    sampled = {d.key: (d.high if d.kind is not Kind.CHOICE else d.choices[-1]) for d in space}
    store.update(changes(space, sampled))
    assert store.current.wall_following.max_speed == 20.0


def test_the_command_exits_2_on_an_unknown_name(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["tune", "--params-only", "max_sped", "--trials", "1"]) == 2
    assert "unknown parameter" in capsys.readouterr().err
    assert main(["tune", "--groups", "nope"]) == 2
    assert "unknown group" in capsys.readouterr().err
