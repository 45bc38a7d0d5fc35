"""client/web/js/messages.js against proto's JSON Schema (node-free).

messages.js carries a pruned copy of proto/schema/messages.schema.json between GENERATED markers;
this module is also its generator:

    .venv/bin/python tests/client/test_messages_schema.py --write

The tests fail when the copy is stale (the schema changed and the client was not regenerated), and
when a ``build("<type>", {...})`` call anywhere in client/web/js names a field that the schema's
message does not have or leaves out a required one, so the browser client cannot drift from proto.
"""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]
SCHEMA_PATH = ROOT / "proto" / "schema" / "messages.schema.json"
MESSAGES_JS = ROOT / "client" / "web" / "js" / "messages.js"
JS_DIR = ROOT / "client" / "web" / "js"

BEGIN = "// --- BEGIN GENERATED (from proto/schema/messages.schema.json; do not edit by hand) ---"
END = "// --- END GENERATED ---"

# The JSON Schema keywords the client's validator implements; everything else (titles, descriptions,
# defaults) is documentation and is dropped from the copy.
KEPT_KEYWORDS = (
    "type", "const", "enum", "minimum", "maximum", "exclusiveMinimum", "exclusiveMaximum",
    "minItems", "maxItems", "prefixItems", "items", "anyOf", "$ref", "additionalProperties",
    "properties", "required",
)


def load_schema() -> dict[str, Any]:
    """The exported schema; generated from proto.messages when the file has not been exported yet."""
    if SCHEMA_PATH.exists():
        return json.loads(SCHEMA_PATH.read_text(encoding="utf-8"))  # type: ignore[no-any-return]
    from pydantic.json_schema import models_json_schema

    from proto import messages

    _, schema = models_json_schema([(m, "validation") for m in messages.ALL_MESSAGES])
    return schema


def schema_defs(schema: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """Message and sub-model definitions by name ($defs or definitions)."""
    defs = schema.get("$defs") or schema.get("definitions")
    if not isinstance(defs, dict) or not defs:
        raise AssertionError(f"{SCHEMA_PATH}: no $defs with the message models")
    return defs


def prune(spec: Any) -> Any:
    """Keep only the validation keywords the JS validator understands, recursively."""
    if isinstance(spec, list):
        return [prune(s) for s in spec]
    if not isinstance(spec, dict):
        return spec
    out: dict[str, Any] = {}
    for key in KEPT_KEYWORDS:
        if key not in spec:
            continue
        value = spec[key]
        if key == "properties":
            out[key] = {name: prune(v) for name, v in value.items()}
        elif key == "additionalProperties":
            if isinstance(value, bool):
                out[key] = value
        elif key in ("items", "prefixItems", "anyOf"):
            out[key] = prune(value)
        else:
            out[key] = value
    return out


def message_types(defs: dict[str, dict[str, Any]]) -> dict[str, str]:
    """Wire `type` tag → definition name, for every definition tagged with a constant `type`."""
    types: dict[str, str] = {}
    for name, d in sorted(defs.items()):
        tag = d.get("properties", {}).get("type", {}).get("const")
        if isinstance(tag, str):
            types[tag] = name
    return types


def protocol_version(schema: dict[str, Any], defs: dict[str, dict[str, Any]]) -> int:
    for key in ("protocol_version", "x-protocol-version"):
        if isinstance(schema.get(key), int):
            return int(schema[key])
    return int(defs["Hello"]["properties"]["protocol_version"]["default"])


def render_generated_block(schema: dict[str, Any]) -> str:
    """The text between (and including) the GENERATED markers of messages.js."""
    defs = schema_defs(schema)
    pruned = {name: prune(defs[name]) for name in sorted(defs)}
    version = protocol_version(schema, defs)
    lines = [
        BEGIN,
        f"export const PROTOCOL_VERSION = {version};",
        f"export const SUBPROTOCOL = {json.dumps(schema.get('subprotocol', f'ibr-v{version}'))};",
        f"export const CLOSE_CODES = {json.dumps(schema.get('close_codes', {}), indent=2)};",
        f"export const TYPES = {json.dumps(message_types(defs), indent=2)};",
        "export const DEFS = {",
        ",\n".join(f"  {json.dumps(n)}: {json.dumps(s, ensure_ascii=False)}" for n, s in pruned.items()),
        "};",
        END,
    ]
    return "\n".join(lines)


def current_block(js: str) -> str:
    start, end = js.find(BEGIN), js.find(END)
    assert start >= 0 and end > start, f"{MESSAGES_JS} lost its GENERATED markers"
    return js[start:end + len(END)]


def write_generated(schema: dict[str, Any]) -> None:
    js = MESSAGES_JS.read_text(encoding="utf-8")
    MESSAGES_JS.write_text(js.replace(current_block(js), render_generated_block(schema)), encoding="utf-8")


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
        "regenerate: .venv/bin/python tests/client/test_messages_schema.py --write")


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


def test_pose_convention_is_stated_in_the_client() -> None:
    """The wire convention must be the one the client code says it sends."""
    js = MESSAGES_JS.read_text(encoding="utf-8")
    assert "camera-to-world" in js and "+y down" in js and "(w, x, y, z)" in js


if __name__ == "__main__":
    if sys.argv[1:] == ["--write"]:
        write_generated(load_schema())
        print(f"wrote {MESSAGES_JS.relative_to(ROOT)}")
    else:
        print(__doc__)
        sys.exit(2)
