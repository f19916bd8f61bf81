"""Errors raised by :mod:`delay_control.bag`.

Every error names what is wrong (the path, the topic, the type) so that a user
analysing a bag on a laptop can act on the message alone.
"""

from __future__ import annotations

from delay_control.core.errors import DelayControlError


class BagError(DelayControlError):
    """Base class of every error this package raises about bags."""


class NotABagError(BagError, ValueError):
    """The path is neither a rosbag2 directory nor an MCAP file."""


class UnsupportedBagError(BagError, ValueError):
    """The bag is a rosbag2 bag, but in a form this reader does not handle (e.g. sqlite3)."""


class EmptyBagError(BagError, ValueError):
    """The bag holds no messages at all."""


class TopicNotFoundError(BagError, KeyError):
    """A requested topic is not in the bag; the message lists the topics that are."""

    def __str__(self) -> str:
        # KeyError would quote the message; keep it readable.
        return str(self.args[0]) if self.args else ''


class UnknownTypeError(BagError, KeyError):
    """A message type is unknown to the typestore or has no decoder here."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else ''


class DecodeError(BagError, ValueError):
    """A message could not be deserialised (malformed CDR or definition mismatch)."""


class CorruptBagError(BagError, ValueError):
    """A record inside an otherwise complete bag is damaged (CRC or size mismatch)."""


class BagWriteError(BagError, RuntimeError):
    """Writing a bag failed: existing target, closed writer, unknown topic."""


class RecoverError(BagError, RuntimeError):
    """A bag could not be recovered (nothing readable, or the rewrite failed)."""
