"""Serialize rclpy messages to CDR bytes of their exact length.

``rclpy.serialization.serialize_message`` (rmw_fastrtps) returns a buffer of the
*estimated* size: the real CDR data followed by up to several uninitialised bytes.
Subscribers ignore them, but strict readers do not (rosbags rejects a message with
more than 3 trailing bytes). Messages taken off the wire have the exact length, so a
recorder never needs this; :func:`serialize` is for writing already-built messages
(sample sessions, tests).

:func:`serialized_size` walks the message with its rosidl introspection
(``SLOT_TYPES``) and the plain CDR (XCDR1) rules ROS 2 uses: primitives aligned to
their size relative to the payload start, strings and sequences prefixed by a
4-byte length, fixed arrays without one.
"""

from __future__ import annotations

from typing import Any

ENCAPSULATION_HEADER = 4

_PRIMITIVE_SIZES = {
    "boolean": 1, "octet": 1, "char": 1, "int8": 1, "uint8": 1,
    "int16": 2, "uint16": 2, "wchar": 2,
    "int32": 4, "uint32": 4, "float": 4,
    "int64": 8, "uint64": 8, "double": 8,
    "long double": 8,
}  # fmt: skip


def _align(pos: int, size: int) -> int:
    return pos + (-pos) % size


def _slot_kind(slot: Any) -> str:
    """The rosidl_parser.definition class name of a slot, bounded or not."""
    name = type(slot).__name__
    return {"BoundedString": "UnboundedString", "BoundedSequence": "UnboundedSequence"}.get(name, name)


def _value_size(value: Any, slot: Any, pos: int) -> int:
    """Position after serializing ``value`` (of rosidl type ``slot``) starting at ``pos``."""
    kind = _slot_kind(slot)
    if kind == "BasicType":
        size = _PRIMITIVE_SIZES[slot.typename]
        return _align(pos, size) + size
    if kind == "UnboundedString":
        return _align(pos, 4) + 4 + len(value.encode("utf-8")) + 1
    if kind == "NamespacedType":
        return _message_size(value, pos)
    if kind == "Array":
        return _elements_size(value, slot.value_type, pos)
    if kind == "UnboundedSequence":
        pos = _align(pos, 4) + 4
        return _elements_size(value, slot.value_type, pos) if len(value) else pos
    raise TypeError(f"cannot size a CDR field of kind {kind}")


def _elements_size(values: Any, value_slot: Any, pos: int) -> int:
    if _slot_kind(value_slot) == "BasicType" and len(values):
        size = _PRIMITIVE_SIZES[value_slot.typename]
        return _align(pos, size) + size * len(values)
    for value in values:
        pos = _value_size(value, value_slot, pos)
    return pos


def _message_size(message: Any, pos: int) -> int:
    cls = type(message)
    fields = list(cls.get_fields_and_field_types())
    for name, slot in zip(fields, cls.SLOT_TYPES, strict=True):
        pos = _value_size(getattr(message, name), slot, pos)
    return pos


def serialized_size(message: Any) -> int:
    """Exact CDR length of ``message``, encapsulation header included.

    Raises:
        TypeError: a field kind this module does not size (e.g. ``wstring``).
    """
    return ENCAPSULATION_HEADER + _message_size(message, 0)


def serialize(message: Any) -> bytes:
    """CDR bytes of an rclpy message, cut to their exact length.

    Falls back to rclpy's output as it is when a field cannot be sized.
    """
    from rclpy.serialization import serialize_message

    data = serialize_message(message)
    try:
        size = serialized_size(message)
    except TypeError:
        return data
    return data[:size] if size <= len(data) else data
