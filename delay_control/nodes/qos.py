"""The topic registry's plain QoS (:mod:`delay_control.topics`) as rclpy profiles."""

from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from delay_control import topics


def profile(qos: topics.Qos, depth: int | None = None) -> QoSProfile:
    """``qos`` as an rclpy ``QoSProfile`` (keep_last; ``depth`` overrides its depth)."""
    return QoSProfile(
        depth=qos.depth if depth is None else depth,
        history=HistoryPolicy.KEEP_LAST,
        reliability=ReliabilityPolicy.RELIABLE if qos.reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if qos.transient_local else DurabilityPolicy.VOLATILE,
    )


#: Wall-clock subscriptions (best effort: they match any publisher).
QOS_SUB = profile(topics.SUBSCRIBE)
#: Wall-clock publishers (reliable: they match any subscription).
QOS_PUB = profile(topics.PUBLISH)
#: Lockstep topics at both ends (reliable, transient local, keep_last 1000).
QOS_LOCKSTEP = profile(topics.LOCKSTEP)
