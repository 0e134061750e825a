"""What the Foxglove app accepts of an MCAP channel, checked in Python: the rules its JSON-schema
parser applies (@foxglove/mcap-support's parseJsonSchema, which drops a topic whose schema breaks
one), a message decoded against such a schema, and protobuf messages decoded with the schema the
file itself carries (as Foxglove does: it reads no schema from elsewhere).

The JSON-schema rules: the schema is an object; every object lists its `properties`; a property is
a boolean, a string (plain or base64), a number, an integer (read as uint32), an object, or an
array whose items are one of those but never an array; `oneOf` only of numeric constants.
"""

from __future__ import annotations

import json
import math

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

SCALARS = ("boolean", "string", "number", "integer")


class FoxgloveError(ValueError):
    """What the Foxglove app would report for a channel, where it names the field."""


def parse_json_schema(schema: dict, path: str = "") -> None:
    """Raise FoxgloveError where Foxglove's parser would refuse `schema` (an object's)."""
    where = path or "the schema"
    if schema.get("type") != "object":
        raise FoxgloveError(f'{where}: expected "type": "object", got {schema.get("type")!r}')
    if not isinstance(schema.get("properties"), dict):
        raise FoxgloveError(f"{where}: an object without properties")
    for name, field in schema["properties"].items():
        at = f"{path}.{name}" if path else name
        if "oneOf" in field:
            if not all(isinstance(alt.get("const"), (int, float)) for alt in field["oneOf"]):
                raise FoxgloveError(f"{at}: oneOf alternatives must have number values")
            continue
        kind = field.get("type")
        if kind == "object":
            parse_json_schema(field, at)
        elif kind == "array":
            _parse_items(field.get("items", {}), at)
        elif kind not in SCALARS:
            raise FoxgloveError(f"{at}: unsupported type {kind!r}")
        elif field.get("contentEncoding") not in (None, "base64") or (
            kind != "string" and "contentEncoding" in field
        ):
            raise FoxgloveError(f"{at}: unsupported contentEncoding {field.get('contentEncoding')!r}")


def _parse_items(items: dict, at: str) -> None:
    kind = items.get("type")
    if kind == "object":
        parse_json_schema(items, f"{at}[]")
    elif kind == "array":
        raise FoxgloveError(f"{at}: unsupported type 'array' for array item (nested arrays)")
    elif kind not in SCALARS or "contentEncoding" in items:
        raise FoxgloveError(f"{at}: unsupported type {kind!r} for array item")


def _no_constant(name: str):
    raise FoxgloveError(f"{name} is not JSON (JavaScript's JSON.parse refuses it)")


def decode_json(data: bytes, schema: dict) -> dict:
    """A JSON message as Foxglove's JSON.parse reads it, checked field by field against its schema:
    every value of the type its schema gives, and every key described by the schema (a key it does
    not describe would not show among the topic's fields)."""
    value = json.loads(data, parse_constant=_no_constant)
    _check(value, schema, "")
    return value


def _check(value, schema: dict, at: str) -> None:
    kind = schema.get("type")
    if kind == "object":
        if not isinstance(value, dict):
            raise FoxgloveError(f"{at or 'the message'}: {value!r} is not an object")
        unknown = set(value) - set(schema["properties"])
        if unknown:
            raise FoxgloveError(
                f"{at or 'the message'}: keys the schema does not describe: {sorted(unknown)}"
            )
        for name, item in value.items():
            _check(item, schema["properties"][name], f"{at}.{name}" if at else name)
    elif kind == "array":
        if not isinstance(value, list):
            raise FoxgloveError(f"{at}: {value!r} is not an array")
        for k, item in enumerate(value):
            _check(item, schema["items"], f"{at}[{k}]")
    elif kind == "boolean":
        if not isinstance(value, bool):
            raise FoxgloveError(f"{at}: {value!r} is not a boolean")
    elif kind == "string":
        if not isinstance(value, str):
            raise FoxgloveError(f"{at}: {value!r} is not a string")
    elif kind == "integer":
        if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value < 2**32:
            raise FoxgloveError(f"{at}: {value!r} is not a uint32")
    elif isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise FoxgloveError(f"{at}: {value!r} is not a finite number")


def protobuf_class(name: str, data: bytes):
    """The message class named `name` built from a channel's serialised FileDescriptorSet alone."""
    files = descriptor_pb2.FileDescriptorSet.FromString(data)
    pool = descriptor_pool.DescriptorPool()
    for file in files.file:
        pool.Add(file)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(name))
