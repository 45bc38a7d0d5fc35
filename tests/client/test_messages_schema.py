"""client/web/js/messages.js against proto's JSON Schema (node-free).

messages.js carries a pruned copy of proto/schema/messages.schema.json between GENERATED markers,
written by scripts/generate_client_messages.py. The tests fail when the copy is stale (the schema
changed and the client was not regenerated), and when a ``build("<type>", {...})`` call anywhere in
client/web/js names a field that the schema's message does not have or leaves out a required one, so
the browser client cannot drift from proto.
"""

from __future__ import annotations

import re

from scripts.generate_client_messages import (
    MESSAGES_JS,
    current_block,
    load_schema,
    main,
    message_types,
    render_generated_block,
    schema_defs,
)

JS_DIR = MESSAGES_JS.parent


def _object_literal(text: str, open_brace: int) -> str:
    """The source of the {...} literal starting at `open_brace` (brace-matched; strings skipped)."""
    depth, i, quote = 0, open_brace, ""
    while i < len(text):
        ch = text[i]
        if quote:
            if ch == "\\":
                i += 1
            elif ch == quote:
                quote = ""
        elif text.startswith("//", i):
            i = text.find("\n", i)
            continue
        elif text.startswith("/*", i):
            i = text.find("*/", i) + 1
        elif ch in "\"'`":
            quote = ch
        elif ch in "{[(":
            depth += 1
        elif ch in "}])":
            depth -= 1
            if depth == 0:
                return text[open_brace:i + 1]
        i += 1
    raise AssertionError(f"unbalanced object literal at offset {open_brace}")


def _top_level_keys(literal: str) -> list[str]:
    """Keys of a JS object literal ({a: 1, b, ...rest} → ["a", "b", "..."])."""
    body = re.sub(r"//[^\n]*|/\*.*?\*/", "", literal[1:-1], flags=re.S)
    keys, depth, part, quote = [], 0, "", ""
    parts: list[str] = []
    for ch in body:
        if quote:
            part += ch
            if ch == quote:
                quote = ""
            continue
        if ch in "\"'`":
            quote = ch
        elif ch in "{[(":
            depth += 1
        elif ch in "}])":
            depth -= 1
        if ch == "," and depth == 0:
            parts.append(part)
            part = ""
        else:
            part += ch
    parts.append(part)
    for p in parts:
        p = re.sub(r"//[^\n]*", "", p).strip()
        if not p:
            continue
        if p.startswith("..."):
            keys.append("...")
            continue
        m = re.match(r"""["']?([A-Za-z_$][\w$]*)["']?\s*(:|$)""", p)
        assert m, f"cannot read a key from {p!r}"
        keys.append(m.group(1))
    return keys


def build_calls() -> list[tuple[str, str, list[str]]]:
    """Every `build("<type>", {...})` in client/web/js: (file, type, keys)."""
    calls = []
    for path in sorted(JS_DIR.glob("*.js")):
        # Comments out (they quote build() in prose); a "//" inside a string only shortens that line.
        text = re.sub(r"/\*.*?\*/|//[^\n]*", "", path.read_text(encoding="utf-8"), flags=re.S)
        for m in re.finditer(r"""\bbuild\(\s*["'](\w+)["']\s*,\s*\{""", text):
            literal = _object_literal(text, m.end() - 1)
            calls.append((path.name, m.group(1), _top_level_keys(literal)))
    return calls


# --------------------------------------------------------------------------------------------- tests
def test_generated_block_matches_schema() -> None:
    js = MESSAGES_JS.read_text(encoding="utf-8")
    expected = render_generated_block(load_schema())
    assert current_block(js) == expected, (
        "client/web/js/messages.js is stale against proto/schema/messages.schema.json; "
        "regenerate: .venv/bin/python scripts/generate_client_messages.py")
    assert main(["--check"]) == 0


def test_client_messages_cover_the_wire_types() -> None:
    types = message_types(schema_defs(load_schema()))
    for tag in ("hello", "pose", "set_viewport", "set_mode", "scene_info", "error", "frame"):
        assert tag in types, f"schema has no message tagged {tag!r}; the browser client needs it"


def test_build_calls_use_only_schema_fields() -> None:
    defs = schema_defs(load_schema())
    types = message_types(defs)
    calls = build_calls()
    sent = {t for _, t, _ in calls}
    assert {"hello", "pose", "set_mode", "set_viewport"} <= sent, f"client sends only {sorted(sent)}"
    for file, tag, keys in calls:
        assert tag in types, f"{file}: build({tag!r}, ...) but the schema has no such message"
        props = defs[types[tag]].get("properties", {})
        unknown = [k for k in keys if k != "..." and k not in props]
        assert not unknown, (
            f"{file}: build({tag!r}) sets {unknown}, not fields of {types[tag]}: {sorted(props)}")
        if "..." not in keys:
            missing = [k for k in defs[types[tag]].get("required", []) if k not in keys and k != "type"]
            assert not missing, f"{file}: build({tag!r}) leaves out required {missing}"
