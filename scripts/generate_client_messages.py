"""The browser's copy of the message schema: ``python scripts/generate_client_messages.py [--check]``.

client/web/js/messages.js carries, between its GENERATED markers, a pruned copy of
proto/schema/messages.schema.json (itself exported from proto.messages by ``python -m proto.schema_export``;
run that first when the messages changed): the protocol version, the subprotocol, the close codes, the
``type`` tag → definition table and every definition reduced to the validation keywords that the
client's validator implements. This script rewrites that block; ``--check`` exits 1 when the committed
block differs from what the schema gives (tests/client/test_messages_schema.py runs the same functions).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
SCHEMA_PATH = ROOT / "proto" / "schema" / "messages.schema.json"
MESSAGES_JS = ROOT / "client" / "web" / "js" / "messages.js"

BEGIN = "// --- BEGIN GENERATED (from proto/schema/messages.schema.json; do not edit by hand) ---"
END = "// --- END GENERATED ---"

KEPT_KEYWORDS = (
    "type",
    "const",
    "enum",
    "minimum",
    "maximum",
    "exclusiveMinimum",
    "exclusiveMaximum",
    "minItems",
    "maxItems",
    "prefixItems",
    "items",
    "anyOf",
    "$ref",
    "additionalProperties",
    "properties",
    "required",
)
"""The JSON Schema keywords the client's validator implements; everything else (titles, descriptions,
defaults) is documentation and is left out of the copy."""


def load_schema(path: Path = SCHEMA_PATH) -> dict[str, Any]:
    """The exported message schema (proto/schema/messages.schema.json)."""
    doc = json.loads(path.read_text(encoding="utf-8"))
    if not isinstance(doc, dict):
        raise ValueError(f"{path}: not a JSON Schema document")
    return doc


def schema_defs(schema: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """Message and sub-model definitions by name (``$defs``)."""
    defs = schema.get("$defs")
    if not isinstance(defs, dict) or not defs:
        raise ValueError("the schema has no $defs with the message models")
    return defs


def prune(spec: Any) -> Any:
    """`spec` with only the validation keywords the JS validator understands, recursively."""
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
    """Wire ``type`` tag → definition name, for every definition tagged with a constant ``type``."""
    types: dict[str, str] = {}
    for name, d in sorted(defs.items()):
        tag = d.get("properties", {}).get("type", {}).get("const")
        if isinstance(tag, str):
            types[tag] = name
    return types


def render_generated_block(schema: dict[str, Any]) -> str:
    """The text between (and including) the GENERATED markers of messages.js."""
    defs = schema_defs(schema)
    pruned = {name: prune(defs[name]) for name in sorted(defs)}
    lines = [
        BEGIN,
        f"export const PROTOCOL_VERSION = {int(schema['protocol_version'])};",
        f"export const SUBPROTOCOL = {json.dumps(schema['subprotocol'])};",
        f"export const CLOSE_CODES = {json.dumps(schema['close_codes'], indent=2)};",
        f"export const TYPES = {json.dumps(message_types(defs), indent=2)};",
        "export const DEFS = {",
        ",\n".join(f"  {json.dumps(n)}: {json.dumps(s, ensure_ascii=False)}" for n, s in pruned.items()),
        "};",
        END,
    ]
    return "\n".join(lines)


def current_block(js: str) -> str:
    """The GENERATED block of the messages.js source `js` (markers included)."""
    start, end = js.find(BEGIN), js.find(END)
    if start < 0 or end < start:
        raise ValueError(f"{MESSAGES_JS} lost its GENERATED markers")
    return js[start : end + len(END)]


def with_generated_block(js: str, schema: dict[str, Any]) -> str:
    """The messages.js source `js` with its GENERATED block rendered from `schema`."""
    return js.replace(current_block(js), render_generated_block(schema))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="scripts/generate_client_messages.py", description=__doc__)
    parser.add_argument("--check", action="store_true", help="fail if messages.js is out of date")
    args = parser.parse_args(argv)
    js = MESSAGES_JS.read_text(encoding="utf-8")
    updated = with_generated_block(js, load_schema())
    if args.check:
        if updated != js:
            script = Path(__file__).relative_to(ROOT)
            print(f"{MESSAGES_JS} is out of date: run `python {script}`", file=sys.stderr)
            return 1
        return 0
    if updated != js:
        MESSAGES_JS.write_text(updated, encoding="utf-8")
        print(f"wrote {MESSAGES_JS.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
