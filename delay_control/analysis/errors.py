"""Errors of the bag analysis tools; each names what is missing or wrong."""

from __future__ import annotations

from delay_control.core.errors import DelayControlError


class AnalysisError(DelayControlError):
    """A bag cannot be analysed as asked (the message says what is missing)."""


class MissingTopicError(AnalysisError):
    """A topic the analysis needs is not in the bag (the message lists those that are)."""


class WrongTypeError(AnalysisError):
    """A topic has another message type than the analysis needs."""


class MissingConfigError(AnalysisError):
    """The bag stores no experiment configuration, and the command needs one."""


class PlayError(AnalysisError):
    """A bag cannot be played (type not installed, unknown topic, ROS unavailable)."""
