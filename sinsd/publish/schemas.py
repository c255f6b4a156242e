"""JSON Schemas of the Zenoh payloads, generated from the pydantic models.

The schemas are committed in ``sinsd/schemas/<topic>.json`` for consumers that do not run
Python; a test regenerates them and fails if they differ. Regenerate with::

    python -m sinsd.publish.schemas

:func:`validate` is a small JSON Schema checker for exactly the keywords these schemas use
(it refuses any other keyword rather than ignore it), so tests and tools need no extra
dependency.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path
from typing import Any

from sinsd.publish.payloads import SCHEMAS

SCHEMA_DIR = Path(__file__).resolve().parent.parent / "schemas"
DIALECT = "https://json-schema.org/draft/2020-12/schema"


def file_name(schema_name: str) -> str:
    """``sinsd.pose/1`` -> ``pose.json``."""
    return schema_name.split(".", 1)[1].split("/", 1)[0] + ".json"


def json_schemas() -> dict[str, dict[str, Any]]:
    """File name -> JSON Schema (of the wire form: serialisation mode, aliases)."""
    out = {}
    for name, model in SCHEMAS.items():
        body = model.model_json_schema(mode="serialization", by_alias=True)
        out[file_name(name)] = {"$schema": DIALECT, "$id": name, **body}
    return out


def render(schema: dict[str, Any]) -> str:
    """The committed text of one schema (stable key order, trailing newline)."""
    return json.dumps(schema, indent=2, ensure_ascii=False) + "\n"


def write_schemas(directory: Path = SCHEMA_DIR) -> list[Path]:
    """Write every schema into ``directory``; returns the paths written."""
    directory.mkdir(parents=True, exist_ok=True)
    paths = []
    for fname, schema in json_schemas().items():
        path = directory / fname
        path.write_text(render(schema), encoding="utf-8")
        paths.append(path)
    return paths


# --- a minimal validator -------------------------------------------------------------------

_ANNOTATIONS = {"title", "description", "default", "$schema", "$id", "$defs", "examples"}
_TYPES = {
    "object": lambda v: isinstance(v, dict),
    "array": lambda v: isinstance(v, list),
    "string": lambda v: isinstance(v, str),
    "boolean": lambda v: isinstance(v, bool),
    "null": lambda v: v is None,
    "integer": lambda v: (isinstance(v, int) and not isinstance(v, bool))
    or (isinstance(v, float) and v.is_integer()),
    "number": lambda v: isinstance(v, int | float) and not isinstance(v, bool)
    and math.isfinite(v),
}


def validate(instance: Any, schema: dict[str, Any]) -> list[str]:
    """Check ``instance`` (decoded JSON) against ``schema``; returns the errors (empty = valid).

    Supports type, const, enum, properties, required, additionalProperties, items, minItems,
    maxItems, minLength, minimum, maximum, exclusiveMinimum, exclusiveMaximum, anyOf and local
    ``$ref`` into ``$defs``. Raises ``ValueError`` on any other keyword.
    """
    errors: list[str] = []
    _check(instance, schema, schema, "$", errors)
    return errors


def _check(v: Any, s: dict[str, Any], root: dict[str, Any], at: str, errors: list[str]) -> None:
    for key, arg in s.items():
        if key in _ANNOTATIONS:
            continue
        if key == "$ref":
            if not arg.startswith("#/$defs/"):
                raise ValueError(f"only local $ref is supported: {arg}")
            _check(v, root["$defs"][arg.removeprefix("#/$defs/")], root, at, errors)
        elif key == "type":
            types = arg if isinstance(arg, list) else [arg]
            if not any(_TYPES[t](v) for t in types):
                errors.append(f"{at}: expected {'/'.join(types)}, got {type(v).__name__}")
                return
        elif key == "const":
            if v != arg:
                errors.append(f"{at}: expected {arg!r}, got {v!r}")
        elif key == "enum":
            if v not in arg:
                errors.append(f"{at}: expected one of {arg}, got {v!r}")
        elif key == "anyOf":
            if all(_errors_of(v, sub, root, at) for sub in arg):
                errors.append(f"{at}: matches none of anyOf")
        elif key in ("properties", "required", "additionalProperties"):
            if isinstance(v, dict):
                _check_object(v, key, arg, s, root, at, errors)
        elif key in ("items", "minItems", "maxItems"):
            if isinstance(v, list):
                _check_array(v, key, arg, root, at, errors)
        elif key == "minLength":
            if isinstance(v, str) and len(v) < arg:
                errors.append(f"{at}: shorter than {arg}")
        elif key in ("minimum", "maximum", "exclusiveMinimum", "exclusiveMaximum"):
            if _TYPES["number"](v) and not _in_bound(v, key, arg):
                errors.append(f"{at}: {v!r} violates {key} {arg!r}")
        else:
            raise ValueError(f"unsupported JSON Schema keyword {key!r} at {at}")


def _errors_of(v: Any, s: dict[str, Any], root: dict[str, Any], at: str) -> list[str]:
    errors: list[str] = []
    _check(v, s, root, at, errors)
    return errors


def _check_object(v: dict[str, Any], key: str, arg: Any, s: dict[str, Any],
                  root: dict[str, Any], at: str, errors: list[str]) -> None:
    props = s.get("properties", {})
    if key == "properties":
        for name, sub in arg.items():
            if name in v:
                _check(v[name], sub, root, f"{at}.{name}", errors)
    elif key == "required":
        errors += [f"{at}: missing {name!r}" for name in arg if name not in v]
    elif arg is False:
        errors += [f"{at}: unexpected {name!r}" for name in v if name not in props]
    elif isinstance(arg, dict):
        for name in v:
            if name not in props:
                _check(v[name], arg, root, f"{at}.{name}", errors)


def _check_array(v: list[Any], key: str, arg: Any, root: dict[str, Any], at: str,
                 errors: list[str]) -> None:
    if key == "items":
        for i, item in enumerate(v):
            _check(item, arg, root, f"{at}[{i}]", errors)
    elif key == "minItems" and len(v) < arg:
        errors.append(f"{at}: fewer than {arg} items")
    elif key == "maxItems" and len(v) > arg:
        errors.append(f"{at}: more than {arg} items")


def _in_bound(v: float, key: str, bound: float) -> bool:
    return {"minimum": v >= bound, "maximum": v <= bound,
            "exclusiveMinimum": v > bound, "exclusiveMaximum": v < bound}[key]


def main(argv: list[str] | None = None) -> int:
    """Write the schemas (``--check``: only compare, exit 1 if the committed ones differ)."""
    args = sys.argv[1:] if argv is None else argv
    if "--check" in args:
        stale = [f for f, s in json_schemas().items()
                 if not (SCHEMA_DIR / f).is_file()
                 or (SCHEMA_DIR / f).read_text(encoding="utf-8") != render(s)]
        for f in stale:
            print(f"stale: {SCHEMA_DIR / f}", file=sys.stderr)
        return 1 if stale else 0
    for path in write_schemas():
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
