"""A port of the walk Foxglove Studio's (and Lichtblick's) JSON-message parser makes
over a channel's JSON Schema (@foxglove/mcap-support, parseJsonSchema) to build the
datatypes its panels use. Where it throws, the app drops the channel; so does this.

Per property: a `type` of boolean, string (base64 `contentEncoding`: bytes), number,
integer, object (walked), or array whose `items` has one of those types (arrays of
arrays are refused); a `oneOf` only of numeric consts (an enum). Anything else --
`$ref`, `anyOf`, a type list, a missing type -- is refused.
"""

from __future__ import annotations

PRIMITIVES = ("boolean", "string", "number", "integer")


class Unsupported(ValueError):
    pass


def walk(schema: dict, type_name: str) -> int:
    """Raise Unsupported as the parser would; else the number of fields it would see."""
    return _object(schema, type_name)


def _object(node: dict, path: str) -> int:
    if node.get("type") != "object":
        raise Unsupported(f'Expected "type": "object" for schema {path}')
    n = 0
    for name, field in (node.get("properties") or {}).items():
        key = f"{path}.{name}"
        n += 1
        if isinstance(field.get("oneOf"), list):
            if all(isinstance(a.get("const"), (int, float)) for a in field["oneOf"]):
                continue
            raise Unsupported(f"Unsupported type for {key}: oneOf alternatives must be numbers")
        kind = field.get("type")
        if kind in PRIMITIVES:
            continue
        if kind == "object":
            n += _object(field, key)
        elif kind == "array":
            items = field.get("items")
            if not isinstance(items, dict):
                raise Unsupported(f"Unsupported or missing items for {key}")
            if items.get("type") in PRIMITIVES:
                continue
            if items.get("type") == "object":
                n += _object(items, f"{key}[]")
            elif items.get("type") == "array":
                raise Unsupported(f"Nested arrays are not supported ({key})")
            else:
                raise Unsupported(f"Unsupported type for items of {key}: {items.get('type')!r}")
        else:
            raise Unsupported(f"Unsupported or missing type for {key}: {kind!r}")
    return n
