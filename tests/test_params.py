from __future__ import annotations

import json
from pathlib import Path

import pytest

from carctl.params import (
    LiveParams,
    ParamError,
    ParamStore,
    parse_value,
    read_params_file,
    resolve,
    schema,
)


def test_set_validates_and_applies() -> None:
    store = ParamStore()
    assert store.set("dynamic_friction", 0.8) == 0.8
    assert store.current.general.dynamic_friction == 0.8
    assert store.get("general.dynamic_friction") == 0.8


def test_invalid_change_applies_nothing() -> None:
    store = ParamStore()
    before = store.current
    with pytest.raises(ParamError) as exc:
        store.update({"dynamic_friction": 0.7, "disparity_threshold": 99.0})
    assert "less than or equal" in exc.value.reason
    assert store.current is before


def test_unknown_and_ambiguous_names() -> None:
    with pytest.raises(ParamError, match="unknown parameter"):
        resolve("no_such_thing")
    with pytest.raises(ParamError, match="unknown group"):
        resolve("nogroup.x")
    with pytest.raises(ParamError, match="has no parameter"):
        resolve("general.x")
    assert resolve("general.driver") == ("general", "driver")


def test_parse_value() -> None:
    assert parse_value("true") is True
    assert parse_value("2.5") == 2.5
    assert parse_value("wf5") == "wf5"


def test_persistence_keeps_only_changes_and_survives_restart(tmp_path: Path) -> None:
    path = tmp_path / "params.json"
    store = ParamStore(persist_to=path)
    store.set("dynamic_friction", 0.7)
    assert json.loads(path.read_text()) == {"general": {"dynamic_friction": 0.7}}
    restored = read_params_file(path)
    assert restored.general.dynamic_friction == 0.7
    store.reset()
    assert json.loads(path.read_text()) == {}
    assert list(tmp_path.iterdir()) == [path]  # no temporary files left behind


def test_reset_group_and_listener() -> None:
    store = ParamStore()
    seen: list[dict[str, object]] = []
    store.subscribe(lambda _new, flat: seen.append(flat))
    store.update({"disparity_threshold": 0.5, "dynamic_friction": 0.9})
    store.reset(["disparity"])
    assert store.current.disparity == LiveParams().disparity
    assert store.current.general.dynamic_friction == 0.9
    assert len(seen) == 2


def test_params_file_errors(tmp_path: Path) -> None:
    bad = tmp_path / "p.json"
    bad.write_text("{nope")
    with pytest.raises(ParamError, match="not valid JSON"):
        read_params_file(bad)
    bad.write_text(json.dumps({"general": {"bogus": 1}}))
    with pytest.raises(ParamError) as exc:
        read_params_file(bad)
    assert exc.value.source == str(bad) and exc.value.key == "general.bogus"


def test_schema_has_metadata_for_every_parameter() -> None:
    entries = schema()
    assert len(entries) == sum(len(type(g).model_fields) for g in LiveParams().__dict__.values())
    for e in entries:
        assert e["description"], e
        if e["type"] in ("float", "int"):
            assert e["min"] is not None and e["max"] is not None, e
    driver = next(e for e in entries if e["name"] == "driver")
    assert driver["type"] == "enum" and "disparity" in driver["choices"]
