"""Errors raised by the core."""

from __future__ import annotations


class DelayControlError(Exception):
    """Base class of every error this package raises on purpose."""


class ConfigError(DelayControlError, ValueError):
    """A parameter, gain or experiment setting is invalid; the message names it."""


class InputError(DelayControlError, ValueError):
    """A measurement or reference handed to the core is unusable (NaN, wrong shape)."""
