"""Message types without ROS: typestore access, definitions, (de)serialisation, from :mod:`rosbags` (Jazzy).

Schema text follows rosbag2's ``ros2msg`` encoding: the top-level definition, then each dependency after
a line of 80 ``=`` and a line ``MSG: <type>``, ``<type>`` written as the fields name it (``std_msgs/Header``),
as rosbag2_cpp's ``LocalMessageDefinitionSource`` heads its sections: decoders (Foxglove's
``@foxglove/rosmsg``, ``mcap_ros2``) look a field's type up by that name, so the form
``MSG: std_msgs/msg/Header`` leaves them without a definition. The text is what rosbags generates for
Jazzy (``generate_msgdef``): rosbag2 also copies the ``.msg`` files' comments, which no decoder reads.
"""

from __future__ import annotations

from functools import lru_cache
from typing import TYPE_CHECKING, Any

from rosbags.typesys import Stores, TypesysError, get_types_from_idl, get_types_from_msg, get_typestore

from ..errors import DecodeError, UnknownTypeError

if TYPE_CHECKING:
    from collections.abc import Iterable

    from rosbags.typesys.store import Typestore


@lru_cache(maxsize=1)
def jazzy_typestore() -> Typestore:
    """Return the (shared, cached) rosbags typestore of ROS 2 Jazzy."""
    return get_typestore(Stores.ROS2_JAZZY)


def _store(typestore: Typestore | None) -> Typestore:
    return jazzy_typestore() if typestore is None else typestore


def _require(msgtype: str, typestore: Typestore) -> None:
    if msgtype not in typestore.fielddefs:
        msg = (
            f'message type {msgtype!r} is unknown to the typestore; use a full name '
            "like 'sensor_msgs/msg/JointState' or pass msgdef= for custom types"
        )
        raise UnknownTypeError(msg)


def message_definition(msgtype: str, typestore: Typestore | None = None) -> str:
    """Return the ``ros2msg`` schema text of a type, with its dependencies.

    Args:
        msgtype: Full type name, e.g. ``'sensor_msgs/msg/JointState'``.
        typestore: Typestore to take the definition from (default: Jazzy).

    Returns:
        Definition text in rosbag2's concatenated format.

    Raises:
        UnknownTypeError: The type is not in the typestore.
    """
    store = _store(typestore)
    _require(msgtype, store)
    text, _ = store.generate_msgdef(msgtype, ros_version=2)
    return text


def type_hash(msgtype: str, typestore: Typestore | None = None) -> str:
    """Return the ``RIHS01_...`` type description hash that Jazzy stores per topic.

    Raises:
        UnknownTypeError: The type is not in the typestore.
    """
    store = _store(typestore)
    _require(msgtype, store)
    return store.hash_rihs01(msgtype)


def serialize(msgtype: str, msg: object, typestore: Typestore | None = None) -> bytes:
    """Serialise a message object to little-endian CDR, as rclpy would.

    Args:
        msgtype: Full type name.
        msg: Message object built from ``typestore.types[msgtype]`` (see :func:`new_message`).
        typestore: Typestore (default: Jazzy).

    Returns:
        CDR bytes including the 4-byte encapsulation header ``00 01 00 00``.
    """
    store = _store(typestore)
    _require(msgtype, store)
    return bytes(store.serialize_cdr(msg, msgtype, little_endian=True))


def deserialize(data: bytes | memoryview, msgtype: str, typestore: Typestore | None = None) -> Any:
    """Deserialise CDR bytes into a rosbags message object.

    Raises:
        UnknownTypeError: The type is not in the typestore.
        DecodeError: The bytes are not a valid message of that type.
    """
    store = _store(typestore)
    _require(msgtype, store)
    try:
        return store.deserialize_cdr(data, msgtype)
    except Exception as exc:  # rosbags raises SerdeError, struct.error, ...
        msg = f'cannot deserialise a {msgtype} message ({len(data)} bytes): {exc}'
        raise DecodeError(msg) from exc


def new_message(msgtype: str, typestore: Typestore | None = None, **fields: Any) -> Any:
    """Build a message object of ``msgtype`` from keyword fields (rosbags dataclass).

    Raises:
        UnknownTypeError: The type is not in the typestore.
    """
    store = _store(typestore)
    _require(msgtype, store)
    return store.types[msgtype](**fields)


def typestore_from_schemas(schemas: Iterable[tuple[str, str, str]]) -> Typestore:
    """Build a typestore from the schemas stored in a bag.

    Definitions in the bag win, so bags of other distributions or with custom
    types decode as they were written; a type whose schema is missing or does
    not parse falls back to the Jazzy definition.  Results are cached by schema
    content (building one generates code), so treat the store as read-only.

    Args:
        schemas: ``(name, encoding, text)`` triples, e.g. MCAP schema records.

    Returns:
        A typestore knowing every type that could be resolved.
    """
    return _typestore_from_schemas(tuple(sorted(set(schemas))))


@lru_cache(maxsize=32)
def _typestore_from_schemas(schemas: tuple[tuple[str, str, str], ...]) -> Typestore:
    store = get_typestore(Stores.EMPTY)
    missing: list[str] = []
    for name, encoding, text in schemas:
        try:
            if encoding == 'ros2msg' and text.strip():
                store.register(get_types_from_msg(text, name))
            elif encoding in {'ros2idl', 'omgidl'} and text.strip():
                store.register(get_types_from_idl(text))
            else:
                missing.append(name)
        except (TypesysError, ValueError, KeyError, IndexError):
            missing.append(name)
    jazzy = jazzy_typestore()
    for name in missing:
        if name in store.fielddefs or name not in jazzy.fielddefs:
            continue
        text, _ = jazzy.generate_msgdef(name, ros_version=2)
        try:
            store.register(get_types_from_msg(text, name))
        except TypesysError:
            continue
    return store
