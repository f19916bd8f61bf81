"""Open rosbag2 MCAP bags (complete or cut short) and decode topics to arrays.

Bags need not come from this package: anything with MCAP profile ``ros2`` and CDR messages works
(``ros2 bag record -s mcap``, ``rosbags``). :class:`Bag` joins the two halves of this package: the
files, topics and serialised messages (:mod:`.storage`) and their decoding (:mod:`.messages`).
Messages are read chunk by chunk and only the requested topics are kept, so memory grows with the
data asked for, not with the bag.
"""

from __future__ import annotations

from functools import cached_property
from typing import TYPE_CHECKING, Any

import numpy as np

from .errors import DecodeError
from .messages.decoders import (
    decode_diagnostics,
    decode_joint_states,
    decode_joint_trajectory,
    decode_multi_array,
    decoder_for,
)
from .messages.schemas import typestore_from_schemas
from .storage.files import open_files
from .storage.info import bag_info
from .storage.raw_bag import RawBag

if TYPE_CHECKING:
    import os
    from collections.abc import Iterator, Sequence

    from rosbags.typesys.store import Typestore

    from .messages.results import DiagnosticsSample, JointStateArrays, JointTrajectoryArrays, MultiArrayArrays


class Bag(RawBag):
    """An opened bag, its topics decoded on request; create with :func:`open_bag`."""

    @cached_property
    def typestore(self) -> Typestore:
        """Typestore built from the schemas in the bag (Jazzy for what they lack)."""
        seen: dict[str, tuple[str, str, str]] = {}
        for mf in self.files:
            for schema in mf.schemas.values():
                seen.setdefault(schema.name, (schema.name, schema.encoding, schema.data.decode(errors='replace')))
        store = typestore_from_schemas(seen.values())
        missing = [t.msgtype for t in self.topics.values() if t.msgtype and t.msgtype not in store.fielddefs]
        if missing:
            store = typestore_from_schemas([*seen.values(), *((m, '', '') for m in missing)])
        return store

    def joint_states(self, topic: str, joints: Sequence[str] | None = None) -> JointStateArrays:
        """Decode a ``sensor_msgs/msg/JointState`` topic (columns by joint name).

        Args:
            topic: Topic name.
            joints: Column order; default all joints in order of first appearance.
        """
        return decode_joint_states(self.raw(topic), self.typestore, joints)

    def joint_trajectory(self, topic: str, joints: Sequence[str] | None = None) -> JointTrajectoryArrays:
        """Decode the first point of a ``trajectory_msgs/msg/JointTrajectory`` topic."""
        return decode_joint_trajectory(self.raw(topic), self.typestore, joints)

    def multi_array(self, topic: str) -> MultiArrayArrays:
        """Decode a ``std_msgs/msg/Float64MultiArray`` topic to ``(N, K)``."""
        return decode_multi_array(self.raw(topic), self.typestore)

    def diagnostics(self, topic: str) -> list[DiagnosticsSample]:
        """Decode a ``diagnostic_msgs/msg/DiagnosticArray`` topic (per message)."""
        return decode_diagnostics(self.raw(topic), self.typestore)

    def decode(self, topic: str, **options: Any) -> Any:
        """Decode a topic with the decoder of its type (options go to the decoder).

        Raises:
            UnknownTypeError: No array decoder for the topic's type.
        """
        info = self.topic(topic)
        return decoder_for(info.msgtype, topic)(self.raw(topic), self.typestore, **options)

    def messages(self, topics: str | Sequence[str] | None = None) -> Iterator[tuple[str, int, int, Any]]:
        """Deserialise messages one by one with rosbags: ``(topic, log_ns, publish_ns, msg)``.

        Messages come chunk by chunk in file order, sorted by log time within a
        chunk (log-time order overall for rosbag2 and this package's bags).

        Raises:
            TopicNotFoundError: A topic is not in the bag.
            DecodeError: A message does not deserialise.
        """
        names = list(self.topics) if topics is None else [topics] if isinstance(topics, str) else list(topics)
        infos = {name: self.topic(name) for name in names}
        store = self.typestore
        for name, batch in self.batches(infos):
            msgtype = infos[name].msgtype
            for i in np.argsort(batch.log_time, kind='stable').tolist():
                try:
                    msg = store.deserialize_cdr(batch.payload(i), msgtype)
                except Exception as exc:
                    text = f'a {msgtype} message of topic {name} does not deserialise: {exc}'
                    raise DecodeError(text) from exc
                yield name, int(batch.log_time[i]), int(batch.publish_time[i]), msg

    def info(self) -> dict[str, Any]:
        """Summary dict (see :func:`delay_control.bag.storage.info.bag_info`)."""
        return bag_info(self)


def open_bag(path: str | os.PathLike[str], *, force_scan: bool = False, validate_crcs: bool = False) -> Bag:
    """Open a bag directory or ``.mcap`` file for reading.

    Files cut short (no summary/footer) are scanned up to their first
    incomplete record; :attr:`Bag.truncated` and :attr:`Bag.reports` tell what
    was recovered.

    Args:
        path: Bag directory, its ``metadata.yaml``, or an ``.mcap`` file.
        force_scan: Ignore MCAP summaries and scan the data sections.
        validate_crcs: Check chunk CRCs of complete files as well (scans always do).

    Raises:
        NotABagError: Not a bag.
        UnsupportedBagError: A bag form this reader does not handle.
    """
    return Bag(*open_files(path, force_scan=force_scan, validate_crcs=validate_crcs))
