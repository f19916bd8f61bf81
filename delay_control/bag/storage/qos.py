"""QoS profiles as rosbag2 Jazzy stores them, so that ``ros2 bag play`` can offer compatible QoS again.

Version 9 metadata (Jazzy) writes enums as lower-case strings and durations as ``{sec, nsec}``: in
``metadata.yaml`` as a YAML list under ``topic_metadata.offered_qos_profiles``, and in the MCAP channel
metadata key ``offered_qos_profiles`` as the same list serialised to a YAML string
(``rosbag2_storage::serialize_rclcpp_qos_vector``). An infinite duration is ``sec: 9223372036, nsec:
854775807`` (``RMW_DURATION_INFINITE``), what Jazzy records for publishers that set no deadline/lifespan/lease.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING, Any

import yaml

#: libyaml's loader when available: parsing is several times faster.
YAML_LOADER = getattr(yaml, 'CSafeLoader', yaml.SafeLoader)

if TYPE_CHECKING:
    from collections.abc import Sequence

INFINITE: tuple[int, int] = (9223372036, 854775807)

# Version-8 metadata stored the rmw enum integers; map them for reading old bags.
_HISTORY = {0: 'system_default', 1: 'keep_last', 2: 'keep_all', 3: 'unknown'}
_RELIABILITY = {0: 'system_default', 1: 'reliable', 2: 'best_effort', 3: 'unknown', 4: 'best_available'}
_DURABILITY = {0: 'system_default', 1: 'transient_local', 2: 'volatile', 3: 'unknown', 4: 'best_available'}
_LIVELINESS = {0: 'system_default', 1: 'automatic', 3: 'manual_by_topic', 4: 'unknown', 5: 'best_available'}


@dataclass(frozen=True)
class Qos:
    """One offered QoS profile (defaults: ``rclcpp::QoS(10)``, reliable, volatile).

    Attributes:
        history: ``keep_last``, ``keep_all``, ``system_default`` or ``unknown``.
        depth: History depth.
        reliability: ``reliable``, ``best_effort``, ``system_default``, ...
        durability: ``volatile``, ``transient_local``, ``system_default``, ...
        deadline: ``(sec, nsec)``.
        lifespan: ``(sec, nsec)``.
        liveliness: ``automatic``, ``manual_by_topic``, ``system_default``, ...
        liveliness_lease_duration: ``(sec, nsec)``.
        avoid_ros_namespace_conventions: As in rmw.
    """

    history: str = 'keep_last'
    depth: int = 10
    reliability: str = 'reliable'
    durability: str = 'volatile'
    deadline: tuple[int, int] = INFINITE
    lifespan: tuple[int, int] = INFINITE
    liveliness: str = 'automatic'
    liveliness_lease_duration: tuple[int, int] = INFINITE
    avoid_ros_namespace_conventions: bool = False

    def to_dict(self) -> dict[str, Any]:
        """Return the profile in rosbag2 Jazzy (metadata version 9) layout."""
        out = asdict(self)
        for key in ('deadline', 'lifespan', 'liveliness_lease_duration'):
            sec, nsec = out[key]
            out[key] = {'sec': int(sec), 'nsec': int(nsec)}
        order = (
            'history', 'depth', 'reliability', 'durability', 'deadline', 'lifespan',
            'liveliness', 'liveliness_lease_duration', 'avoid_ros_namespace_conventions',
        )
        return {key: out[key] for key in order}

    @classmethod
    def from_dict(cls, dct: dict[str, Any]) -> Qos:
        """Parse one profile of metadata version 8 (integers) or 9 (strings)."""

        def enum(key: str, table: dict[int, str], default: str) -> str:
            value = dct.get(key, default)
            return table.get(value, 'unknown') if isinstance(value, int) else str(value).lower()

        def dur(key: str) -> tuple[int, int]:
            value = dct.get(key) or {}
            return (int(value.get('sec', INFINITE[0])), int(value.get('nsec', INFINITE[1])))

        return cls(
            history=enum('history', _HISTORY, 'keep_last'),
            depth=int(dct.get('depth', 0)),
            reliability=enum('reliability', _RELIABILITY, 'reliable'),
            durability=enum('durability', _DURABILITY, 'volatile'),
            deadline=dur('deadline'),
            lifespan=dur('lifespan'),
            liveliness=enum('liveliness', _LIVELINESS, 'automatic'),
            liveliness_lease_duration=dur('liveliness_lease_duration'),
            avoid_ros_namespace_conventions=bool(dct.get('avoid_ros_namespace_conventions', False)),
        )

    @classmethod
    def from_rclpy(cls, profile: Any) -> Qos:
        """Convert an ``rclpy.qos.QoSProfile`` (duck-typed: rclpy is not imported).

        Durations equal to zero (rmw "unspecified") or to rmw's infinite value
        are both stored as infinite, as rosbag2 records them.
        """

        def name(value: Any) -> str:
            return str(getattr(value, 'name', value)).lower()

        def dur(value: Any) -> tuple[int, int]:
            nanos = int(getattr(value, 'nanoseconds', 0))
            if nanos <= 0 or nanos >= INFINITE[0] * 10**9 + INFINITE[1]:
                return INFINITE
            return divmod(nanos, 10**9)

        return cls(
            history=name(profile.history),
            depth=int(profile.depth),
            reliability=name(profile.reliability),
            durability=name(profile.durability),
            deadline=dur(profile.deadline),
            lifespan=dur(profile.lifespan),
            liveliness=name(profile.liveliness),
            liveliness_lease_duration=dur(profile.liveliness_lease_duration),
            avoid_ros_namespace_conventions=bool(profile.avoid_ros_namespace_conventions),
        )


def normalize_qos(qos: Qos | Sequence[Qos] | None) -> list[Qos]:
    """Return a list of profiles; ``None`` means one default profile."""
    if qos is None:
        return [Qos()]
    if isinstance(qos, Qos):
        return [qos]
    return list(qos)


def qos_to_yaml(profiles: Sequence[Qos]) -> str:
    """Serialise profiles to the YAML string of the MCAP channel metadata."""
    if not profiles:
        return ''
    return yaml.safe_dump([p.to_dict() for p in profiles], sort_keys=False, default_flow_style=False).rstrip('\n')


def qos_from_yaml(text: str | list[Any] | None) -> list[Qos]:
    """Parse ``offered_qos_profiles`` given as YAML string or already-parsed list.

    Unparseable input yields an empty list: QoS is informative for analysis.
    """
    if not text:
        return []
    try:
        items = yaml.load(text, Loader=YAML_LOADER) if isinstance(text, str) else text
        return [Qos.from_dict(item) for item in items or [] if isinstance(item, dict)]
    except (yaml.YAMLError, TypeError, ValueError, AttributeError):
        return []
