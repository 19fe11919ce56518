"""The one Snapshot and what is derived from it: REST's SessionState, the WebSocket's keys."""

from __future__ import annotations

import math
import typing
from dataclasses import fields

import numpy as np
import pytest

from app.live.rest.feedback import WS_KEYS
from app.live.rest.sessions import SessionState
from app.live.snapshot import (
    SNAPSHOT_FIELDS,
    Snapshot,
    field_docs,
    json_types,
    snapshot_fields,
    to_json,
)


def test_every_field_has_a_docstring():
    docs = field_docs(Snapshot)
    assert list(docs) == list(SNAPSHOT_FIELDS) == [f.name for f in fields(Snapshot)]
    assert all(docs.values())
    assert docs["x"] == "EE position (m)."


def test_session_state_is_the_snapshot_field_for_field():
    model = SessionState.model_fields
    docs = field_docs(Snapshot)
    assert list(model) == list(SNAPSHOT_FIELDS)
    assert SessionState.__name__ == "SessionState"
    for name, info in model.items():
        assert info.description is not None and info.description.startswith(docs[name])
        if name != "trail":
            assert info.annotation == json_types()[name] and info.is_required()
    assert model["trail"].annotation == list[list[float]] | None
    assert not model["trail"].is_required()
    assert json_types()["x"] == list[float] and json_types()["trial_id"] == int | None


def test_numpy_fields_say_how_they_go_to_json():
    hints = typing.get_type_hints(Snapshot, include_extras=True)
    arrays = [name for name, hint in hints.items() if typing.get_origin(hint) is typing.Annotated]
    assert arrays == ["q", "x", "handle", "f_person", "f", "v_h", "v_r", "v_s", "x_d", "trail"]


def test_the_websocket_keys_are_snapshot_fields_checked_when_declared():
    assert set(WS_KEYS) <= set(SNAPSHOT_FIELDS)
    assert snapshot_fields("t", "x") == ("t", "x")
    with pytest.raises(ValueError, match="not fields of Snapshot: bogus, y"):
        snapshot_fields("t", "bogus", "y")


def test_to_json_gives_lists_and_null_for_non_finite():
    values = {f.name: None for f in fields(Snapshot)}
    values |= {"x": np.array([1.0, math.nan, 2.0]), "rho": math.inf, "metrics": {"e": math.nan}}
    snapshot = Snapshot(**values)
    assert to_json(snapshot, ("x", "rho", "metrics", "trial_id")) == {
        "x": [1.0, None, 2.0], "rho": None, "metrics": {"e": None}, "trial_id": None,
    }  # fmt: skip
