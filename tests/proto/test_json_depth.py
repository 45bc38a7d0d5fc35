"""`proto.messages.json_depth`: the nesting depth of a JSON text without parsing it, equal to the depth
of the parsed value for every JSON document (property test), and `parse_client_message` refusing deep
messages before `json.loads` sees them."""

from __future__ import annotations

import json
from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st

from proto.messages import MAX_JSON_DEPTH, MessageError, json_depth, parse_client_message

JSON_VALUES = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text(),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(), inner, max_size=4),
    max_leaves=30,
)


def _depth(value: Any) -> int:
    if isinstance(value, list):
        return 1 + max(map(_depth, value), default=0)
    if isinstance(value, dict):
        return 1 + max(map(_depth, value.values()), default=0)
    return 0


@given(JSON_VALUES, st.booleans())
def test_depth_of_the_text_is_depth_of_the_value(value: Any, ascii_only: bool) -> None:
    # text() draws quotes, backslashes and brackets: inside strings they must not count
    assert json_depth(json.dumps(value, ensure_ascii=ascii_only)) == _depth(value)


@pytest.mark.parametrize(
    ("text", "depth"),
    [
        ("1", 0),
        ('"[[["', 0),
        ('["\\\\", [["\\"]"]]]', 3),  # an escaped backslash ends before the quote; an escaped quote does not
        ("[" * 60_000, 60_000),
        ('{"a":' * 100, 100),
    ],
)
def test_known_depths(text: str, depth: int) -> None:
    assert json_depth(text) == depth


def test_messages_deeper_than_the_limit_are_refused_before_parsing() -> None:
    at_limit = (
        '{"type": "stats_request", "x": ' + "[" * (MAX_JSON_DEPTH - 1) + "]" * (MAX_JSON_DEPTH - 1) + "}"
    )
    with pytest.raises(MessageError) as e:  # at the limit: parsed, and refused for its unknown field
        parse_client_message(at_limit)
    assert e.value.code == "invalid_message" and "levels" not in str(e.value)
    deeper = at_limit.replace("[", "[[", 1).replace("]", "]]", 1)
    for text in (deeper, deeper.encode("utf-16"), "[" * 60_000):
        with pytest.raises(MessageError) as e:
            parse_client_message(text)
        assert e.value.code == "invalid_message" and f"at most {MAX_JSON_DEPTH} levels" in str(e.value)
