"""The signal map's plan: built from the config and the DBC alone, and its config errors."""

from __future__ import annotations

import dataclasses
from typing import Any

import pytest

from controller.errors import ConfigError
from controller.runtime.signal_map import SignalMap, build_signal_plan, frame_key


def test_plan_maps_every_input_once_at_its_snapshot_position(et17_settings: Any,
                                                             et17_db: Any) -> None:
    plan = build_signal_plan(et17_settings, et17_db)
    assert plan.input_names == tuple(et17_settings.inputs)
    targets = [t.input_index for p in plan.messages for t in p.mapped.targets]
    assert sorted(targets) == list(range(len(plan.input_names)))
    assert [p.mapped.message_index for p in plan.messages] == list(range(len(plan.messages)))
    keys = {frame_key(p.mapped.frame_id, p.mapped.is_extended) for p in plan.messages}
    assert len(keys) == len(plan.messages)
    for p in plan.messages:
        assert p.mapped.fast is None, "the plan holds no runtime state"
        assert p.decoded[: len(p.mapped.targets)] == [
            et17_settings.inputs[plan.input_names[t.input_index]].signal for t in p.mapped.targets
        ]


def test_signal_map_runs_the_plan(et17_settings: Any, et17_db: Any) -> None:
    plan = build_signal_plan(et17_settings, et17_db)
    sm = SignalMap(et17_settings, et17_db)
    assert sm.snapshot.names == plan.input_names
    assert [m.name for m in sm.messages] == [p.mapped.name for p in plan.messages]
    for m in sm.messages:
        assert sm.message_for(m.frame_id, m.is_extended) is m


def _with_input(settings: Any, name: str, **changes: Any) -> Any:
    inputs = dict(settings.inputs)
    inputs[name] = dataclasses.replace(inputs[name], **changes)
    return dataclasses.replace(settings, inputs=inputs)


def test_unknown_signal_is_named(et17_settings: Any, et17_db: Any) -> None:
    bad = _with_input(et17_settings, "pack_current_a", signal="NoSuchSignal")
    with pytest.raises(ConfigError, match=r"'inputs\.pack_current_a\.signal' = 'NoSuchSignal'"
                                          r" is not a signal of"):
        build_signal_plan(bad, et17_db)


def test_unknown_counter_signal_is_named(et17_settings: Any, et17_db: Any) -> None:
    msg = et17_settings.inputs["pack_current_a"].message
    messages = dict(et17_settings.messages)
    messages[msg] = dataclasses.replace(messages[msg], counter_signal="NoCounter")
    bad = dataclasses.replace(et17_settings, messages=messages)
    with pytest.raises(ConfigError, match=rf"'messages\.{msg}\.counter_signal' = 'NoCounter'"):
        build_signal_plan(bad, et17_db)


def test_two_tables_for_one_frame_are_refused(et17_settings: Any, et17_db: Any) -> None:
    msg = et17_settings.inputs["pack_current_a"].message
    messages = dict(et17_settings.messages)
    messages["Copy"] = dataclasses.replace(messages[msg],
                                           dbc_message=messages[msg].dbc_message or msg)
    bad = _with_input(dataclasses.replace(et17_settings, messages=messages), "pack_current_a",
                      message="Copy")
    with pytest.raises(ConfigError, match="map the same frame ID"):
        build_signal_plan(bad, et17_db)
