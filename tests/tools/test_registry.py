"""Contract test: every tool has the shape the server relies on."""

from __future__ import annotations

import inspect

from pydantic import BaseModel

from tools.errors import InvalidRequest
from tools.registry import TOOLS, TOOLS_BY_NAME, get_tool

EXPECTED = ["observe", "select_views", "look_towards", "ground", "rank_candidates", "plan_mission", "plan_trajectory",
            "execute_mission", "get_drone_state", "return_home", "abort_mission"]


def test_tool_names_and_order():
    assert [t.name for t in TOOLS] == EXPECTED
    assert set(TOOLS_BY_NAME) == set(EXPECTED)


def test_signatures_models_and_descriptions():
    for t in TOOLS:
        params = list(inspect.signature(t.func).parameters)
        assert params == ["ctx", "inp", "progress"], t.name
        assert issubclass(t.input_model, BaseModel) and issubclass(t.output_model, BaseModel)
        assert len(t.description) > 40, t.name
        for name, field in t.input_model.model_fields.items():
            assert field.description, f"{t.name}.{name} has no description for the LLM"
        schema = t.input_model.model_json_schema()
        assert schema["type"] == "object"
        assert isinstance(t.read_only, bool) and isinstance(t.destructive, bool)
        assert not (t.read_only and t.destructive)


def test_annotations():
    assert TOOLS_BY_NAME["execute_mission"].destructive and not TOOLS_BY_NAME["execute_mission"].read_only
    for name in ("observe", "select_views", "ground", "rank_candidates", "plan_mission", "plan_trajectory",
                 "get_drone_state"):
        assert TOOLS_BY_NAME[name].read_only
    assert TOOLS_BY_NAME["observe"].returns_images


def test_unknown_tool_is_typed_error():
    try:
        get_tool("fly_to_moon")
    except InvalidRequest as e:
        assert "observe" in e.hint
    else:  # pragma: no cover
        raise AssertionError("expected InvalidRequest")
