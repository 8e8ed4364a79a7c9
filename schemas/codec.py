"""The one codec: messages to JSON bytes, and bytes back to validated messages."""

from __future__ import annotations

from typing import Any, TypeVar

from pydantic import ValidationError

from schemas.messages import CompressedImage, Message

M = TypeVar("M", bound=Message)

DEFAULT_MAX_BYTES = Message.MAX_BYTES


class DecodeError(ValueError):
    """A payload that is not a valid message of the expected type.

    `reason` is one of: "oversize", "invalid"; `detail` is a short human text.
    """

    def __init__(self, model: type[Message], reason: str, detail: str):
        self.model = model
        self.reason = reason
        self.detail = detail
        super().__init__(f"{model.__name__}: {reason}: {detail}")


def max_bytes(model: type[Message]) -> int:
    return model.MAX_BYTES


def encode(msg: Message) -> bytes:
    """JSON bytes of a message; these same bytes go on the wire and into MCAP."""
    return msg.__pydantic_serializer__.to_json(msg)


def decode(model: type[M], payload: bytes | bytearray | memoryview) -> M:
    """Validate `payload` as `model`; raise DecodeError (never anything else) if it is not."""
    size = len(payload)
    if size > model.MAX_BYTES:
        raise DecodeError(model, "oversize", f"{size} bytes > limit {model.MAX_BYTES}")
    try:
        if not isinstance(payload, bytes):
            payload = bytes(payload)
        return model.model_validate_json(payload, strict=True)
    except ValidationError as err:
        first = err.errors(include_url=False, include_input=False)[:3]
        detail = "; ".join(
            f"{'.'.join(str(p) for p in e['loc']) or '<root>'}: {e['msg']}" for e in first
        )
        if err.error_count() > 3:
            detail += f" (+{err.error_count() - 3} more)"
        raise DecodeError(model, "invalid", detail) from None
    except (ValueError, TypeError, RecursionError) as err:  # e.g. undecodable UTF-8
        raise DecodeError(model, "invalid", str(err)[:200]) from None


def schema_name(model: type[Message]) -> str:
    return model.SCHEMA_NAME or f"pnr.{model.__name__}"


def json_schema(model: type[Message]) -> dict[str, Any]:
    """The JSON Schema an MCAP channel carries for `model` (encoding `jsonschema`)."""
    schema = model.model_json_schema(mode="serialization")
    schema["title"] = schema_name(model)
    if model is CompressedImage:
        # Foxglove reads binary fields of JSON messages as base64 strings.
        schema["properties"]["data"] = {
            "type": "string",
            "contentEncoding": "base64",
            "description": "Compressed image data",
        }
    return schema


def foxglove_schema(model: type[Message]) -> dict[str, Any]:
    """The schema an MCAP channel carries: json_schema() reshaped into the subset
    Foxglove's (and Lichtblick's) JSON message parser takes, so its panels see every
    field: definitions inlined (no $ref), an optional field as its base type, enums and
    literals as strings, fixed-size tuples as arrays, a `type` on every property. It
    describes the same JSON as json_schema(), which stays the one to validate with
    (a None field is still null on the wire)."""
    schema = json_schema(model)
    defs = schema.pop("$defs", {})

    def inline(node: dict) -> dict:
        node = dict(node)
        if "$ref" in node:
            target = defs[node.pop("$ref").rsplit("/", 1)[-1]]
            node = {**target, **node}
        if "anyOf" in node or "oneOf" in node:
            alts = [a for a in node.pop("anyOf", node.pop("oneOf", [])) if a.get("type") != "null"]
            node = {**inline(alts[0]), **node} if alts else {**node, "type": "string"}
        if "prefixItems" in node:  # tuple[float, float, float]: an array of its first type
            node["items"] = node.pop("prefixItems")[0]
        if "type" not in node:
            values = node.get("enum", [node["const"]] if "const" in node else [])
            kinds = {type(v) for v in values}
            node["type"] = "number" if kinds and kinds <= {int, float} else "string"
        out: dict = {}
        for k, v in node.items():
            if k in ("default", "title"):
                continue
            if k == "properties":
                out[k] = {name: inline(field) for name, field in v.items()}
            elif k in ("items", "additionalProperties") and isinstance(v, dict):
                out[k] = inline(v)
            else:
                out[k] = v
        return out

    out = inline(schema)
    out["title"] = schema["title"]
    return out
