"""Checks of run-log files shared by the tests: a JSON-schema checker (the real
``jsonschema`` where it is installed), Foxglove's rules for reading a JSON schema, and
the second MCAP implementation (``@mcap/core`` under Node, tools/mcap-js)."""

from __future__ import annotations

import json
import math
import shutil
import subprocess
from pathlib import Path

import pytest

try:  # the real validator where it is installed; the checker below otherwise
    import jsonschema
except ImportError:
    jsonschema = None

MCAP_JS = Path(__file__).resolve().parents[1] / "tools" / "mcap-js"

ANNOTATIONS = {"title", "description", "$comment"}
CHECKED = {"type", "properties", "required", "items", "minItems", "maxItems", "enum",
           "const", "oneOf", "minimum", "maximum", "additionalProperties"}
TYPES = {"object": dict, "array": list, "string": str, "boolean": bool, "null": type(None)}


def _is(value, type_name: str) -> bool:
    if type_name == "number":
        return isinstance(value, int | float) and not isinstance(value, bool)
    if type_name == "integer":
        return isinstance(value, int) and not isinstance(value, bool)
    return isinstance(value, TYPES[type_name])


def _errors(value, schema: dict, where: str = "$") -> list[str]:
    """A small JSON Schema checker for the keywords in CHECKED (all that the run-log
    schemas use; test_checker_knows_every_keyword_the_schemas_use holds it to that)."""
    out = []
    t = schema.get("type")
    if t is not None and not any(_is(value, name) for name in
                                 (t if isinstance(t, list) else [t])):
        return [f"{where}: {value!r} is not {t}"]
    if "enum" in schema and value not in schema["enum"]:
        out.append(f"{where}: {value!r} not in {schema['enum']}")
    if "const" in schema and value != schema["const"]:
        out.append(f"{where}: {value!r} != {schema['const']!r}")
    if "minimum" in schema and value is not None and value < schema["minimum"]:
        out.append(f"{where}: {value!r} < {schema['minimum']}")
    if "maximum" in schema and value is not None and value > schema["maximum"]:
        out.append(f"{where}: {value!r} > {schema['maximum']}")
    if "oneOf" in schema:
        n = sum(not _errors(value, s, where) for s in schema["oneOf"])
        if n != 1:
            out.append(f"{where}: {value!r} matches {n} of oneOf")
    if isinstance(value, dict):
        out += [f"{where}: missing {k!r}" for k in schema.get("required", ())
                if k not in value]
        props = schema.get("properties", {})
        for k, v in value.items():
            sub = props.get(k, schema.get("additionalProperties", True))
            if sub is False:
                out.append(f"{where}: unexpected {k!r}")
            elif isinstance(sub, dict):
                out += _errors(v, sub, f"{where}.{k}")
    if isinstance(value, list):
        if not schema.get("minItems", 0) <= len(value) <= schema.get("maxItems", math.inf):
            out.append(f"{where}: {len(value)} items")
        for i, v in enumerate(value):
            out += _errors(v, schema.get("items", {}), f"{where}[{i}]")
    return out


def validate(msg, schema) -> list[str]:
    if jsonschema is not None:
        v = jsonschema.Draft202012Validator(schema)
        return [e.message for e in v.iter_errors(msg)]
    return _errors(msg, schema)


def schema_keywords(schema: dict) -> set[str]:
    out = set(schema)
    for k in ("properties",):
        for sub in schema.get(k, {}).values():
            out |= schema_keywords(sub)
    for k in ("items", "additionalProperties"):
        if isinstance(schema.get(k), dict):
            out |= schema_keywords(schema[k])
    for sub in schema.get("oneOf", ()):
        out |= schema_keywords(sub)
    return out


def foxglove_rejects(schema: dict, where: str = "") -> list[str]:
    """What Foxglove's JSON-schema reader (parseJsonSchema.ts in Foxglove's mcap-support,
    which turns a jsonschema channel into message-path datatypes) throws on, ported rule
    by rule: a schema it throws on leaves the channel unreadable in Foxglove."""
    if schema.get("type") != "object" or not isinstance(schema.get("properties"), dict):
        return [f"{where or '$'}: Foxglove needs type object with properties"]
    out = []
    for name, field in schema["properties"].items():
        path = f"{where}.{name}"
        if isinstance(field.get("oneOf"), list):
            if not all(isinstance(a.get("const"), int | float) for a in field["oneOf"]):
                out.append(f"{path}: oneOf alternatives must be numeric consts")
            continue
        t = field.get("type")
        if t == "object":
            out += foxglove_rejects(field, path)
        elif t == "array":
            item = field.get("items", {})
            if item.get("type") == "object":
                out += foxglove_rejects(item, path)
            elif item.get("type") not in ("boolean", "string", "number", "integer"):
                out.append(f"{path}: array item type {item.get('type')!r}")
            elif item.get("contentEncoding") is not None:
                out.append(f"{path}: array item contentEncoding")
        elif t not in ("boolean", "string", "number", "integer"):
            out.append(f"{path}: type {t!r}")
        elif t == "string" and field.get("contentEncoding") not in (None, "base64"):
            out.append(f"{path}: contentEncoding {field['contentEncoding']!r}")
    return out


def _mcap_js() -> Path:
    """tools/mcap-js with its node_modules (installed once, then reused), or a skip that
    says why the Node reader cannot run here."""
    node, npm = shutil.which("node"), shutil.which("npm")
    if node is None or npm is None:
        pytest.skip(f"cross-check with @mcap/core needs node and npm on PATH "
                    f"(node={node}, npm={npm})")
    if not all((MCAP_JS / "node_modules" / p / "package.json").exists()
               for p in ("@mcap/core", "fzstd")):
        try:
            r = subprocess.run([npm, "install", "--no-audit", "--no-fund"], cwd=MCAP_JS,
                               capture_output=True, text=True, timeout=120)
        except subprocess.TimeoutExpired:
            pytest.skip("npm install in tools/mcap-js timed out after 120 s")
        if r.returncode != 0:
            pytest.skip(f"npm install in tools/mcap-js failed: {r.stderr.strip()[-500:]}")
    return MCAP_JS


def node_counts(path: Path) -> dict:
    r = subprocess.run(["node", str(_mcap_js() / "count.js"), str(path)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)
