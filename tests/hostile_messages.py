"""Messages a hostile or broken publisher could send: every field random or at an extreme.

:func:`hostile_message` fills any ROS message type field by field from its interface definition
(``SLOT_TYPES``): integers at their type's limits or random, floats NaN, infinite, the largest
and smallest values or random, strings empty, long or not ASCII, sequences empty, long or random,
nested messages the same way. :func:`extreme_int` and :func:`extreme_float` give single values for
tests that build near-valid messages by hand (a valid encoding with an impossible size, ...).
"""

from __future__ import annotations

import importlib
import math
from typing import Any

import numpy as np
from rosidl_parser.definition import (
    AbstractGenericString,
    AbstractNestedType,
    AbstractSequence,
    Array,
    BasicType,
    NamespacedType,
)

_INT_RANGES = {
    "octet": (0, 2**8 - 1),
    "char": (0, 2**8 - 1),
    "uint8": (0, 2**8 - 1),
    "int8": (-(2**7), 2**7 - 1),
    "uint16": (0, 2**16 - 1),
    "int16": (-(2**15), 2**15 - 1),
    "uint32": (0, 2**32 - 1),
    "int32": (-(2**31), 2**31 - 1),
    "uint64": (0, 2**64 - 1),
    "int64": (-(2**63), 2**63 - 1),
}
_FLOAT_MAX = {"float": float(np.finfo(np.float32).max), "double": float(np.finfo(np.float64).max)}
_TEXTS = ("", "evt3", "rgb8", "16UC2", "é✓ünï 中", "x" * 5000, "/odom", " ")


def extreme_int(rng: np.random.Generator, low: int, high: int) -> int:
    """An integer in [low, high]: one of the limits, their neighbours, 0, 1, or random."""
    choices = [low, high, low + 1, high - 1, 0 if low <= 0 <= high else low, 1 if low <= 1 <= high else high]
    if rng.random() < 0.4:
        return int(rng.integers(low, high, endpoint=True, dtype=np.uint64 if low >= 0 else np.int64))
    return int(choices[int(rng.integers(len(choices)))])


def extreme_float(rng: np.random.Generator, largest: float = _FLOAT_MAX["double"]) -> float:
    """A float: NaN, +-inf, +-largest, +-0, the smallest subnormal, or random at any scale."""
    choices = [
        math.nan,
        math.inf,
        -math.inf,
        largest,
        -largest,
        0.0,
        -0.0,
        5e-324 if largest > 1e38 else 1e-45,
    ]
    if rng.random() < 0.4:
        return float(rng.normal() * 10.0 ** int(rng.integers(-3, 7)))
    return float(choices[int(rng.integers(len(choices)))])


def _basic(rng: np.random.Generator, typename: str) -> Any:
    if typename == "boolean":
        return bool(rng.integers(2))
    if typename in _FLOAT_MAX:
        return extreme_float(rng, _FLOAT_MAX[typename])
    low, high = _INT_RANGES[typename]
    value = extreme_int(rng, low, high)
    return bytes([value]) if typename == "octet" else value


def _message_class(namespaced: NamespacedType) -> Any:
    module = importlib.import_module(".".join(namespaced.namespaces))
    return getattr(module, namespaced.name)


def _length(rng: np.random.Generator, long: int) -> int:
    return int(rng.choice([0, 1, 2, 3, int(rng.integers(4, 64)), long]))


def _value(rng: np.random.Generator, slot: Any, depth: int, max_bytes: int) -> Any:
    if isinstance(slot, BasicType):
        return _basic(rng, slot.typename)
    if isinstance(slot, AbstractGenericString):
        text = _TEXTS[int(rng.integers(len(_TEXTS)))]
        maximum = getattr(slot, "maximum_size", None)
        return text[:maximum] if maximum is not None else text
    if isinstance(slot, NamespacedType):
        return hostile_message(_message_class(slot), rng, depth=depth + 1, max_bytes=max_bytes)
    if isinstance(slot, AbstractNestedType):
        if isinstance(slot, Array):
            size = slot.size
        elif isinstance(slot, AbstractSequence):
            size = _length(rng, 1000 if depth == 0 else 4)
            maximum = getattr(slot, "maximum_size", None)
            if maximum is not None:
                size = min(size, maximum)
        value_type = slot.value_type
        if isinstance(value_type, BasicType) and value_type.typename in ("uint8", "octet", "char"):
            if isinstance(slot, AbstractSequence) and size > 3 and rng.random() < 0.5:
                size = int(rng.integers(4, max_bytes + 1))
            data = rng.integers(0, 256, size, dtype=np.uint8).tobytes()
            if value_type.typename == "octet":
                return [bytes([b]) for b in data] if isinstance(slot, Array) else data
            return list(data) if isinstance(slot, Array) else data
        if isinstance(value_type, NamespacedType) and depth >= 2:
            size = min(size, 1)
        return [_value(rng, value_type, depth + 1, max_bytes) for _ in range(size)]
    msg = f"no hostile value for {slot!r}"
    raise TypeError(msg)


def hostile_message(
    message_type: Any, rng: np.random.Generator, *, depth: int = 0, max_bytes: int = 200_000
) -> Any:
    """A ``message_type`` whose every field is random or extreme (sequences of bytes <= ``max_bytes``)."""
    message = message_type()
    fields = list(message_type.get_fields_and_field_types())
    for name, slot in zip(fields, message_type.SLOT_TYPES, strict=True):
        setattr(message, name, _value(rng, slot, depth, max_bytes))
    return message


def garbage_bytes(rng: np.random.Generator, max_size: int = 5000) -> bytes:
    """Serialized-looking bytes that are no message: a CDR header, then random bytes (or nothing)."""
    header = [b"", b"\x00\x01\x00\x00", b"\x00\x00\x00\x00", b"\x07\x07\x00\x00"][int(rng.integers(4))]
    size = min(max_size, int(rng.choice([0, 3, 17, 200, 5000])))
    return header + rng.integers(0, 256, size, dtype=np.uint8).tobytes()
