"""What each control step of the controller node was computed from: the record ``replay`` needs.

A wall-clock bag alone does not tell which state and reference a command was computed from, how
many periods a late tick held, or which zeros were sent without a step.  The node logs one row of
:data:`FIELDS` per command (:data:`ZERO`: sent without stepping; :data:`REBUILT`: the controller
was rebuilt before it) into a preallocated buffer, published every :data:`BATCH` rows as one
``std_msgs/Int64MultiArray`` on ``~/step_info`` (``layout.dim`` names the fields), the rest on
``flush``.  No ROS import: the node hands in its publisher and message.
"""

from __future__ import annotations

from array import array
from typing import Any

from delay_control import topics

FIELDS = ('seq', 'state_stamp_ns', 'reference_stamp_ns', 'held_periods', 'flags', 'tau_hat_ns')
WIDTH = len(FIELDS)
SEQ, STATE_STAMP, REF_STAMP, HELD, FLAGS, TAU_HAT = range(WIDTH)
#: ``tau_hat_ns`` of a command computed with the window the controller was built with (estimation off).
AS_BUILT = -1
#: Flag bits.
ZERO, REBUILT = 1, 2
#: Rows per published message.
BATCH = 100
#: The topic, relative to the controller node, and as ``run`` records it (:data:`delay_control.topics.STEP_INFO`).
TOPIC = topics.STEP_INFO.name
RUN_TOPIC = topics.STEP_INFO.resolved


class StepLog:
    """Collects one row per command; publishes full batches (and the rest on :meth:`flush`).

    Args:
        publisher: Has ``publish(msg)``.
        msg: A ``std_msgs/Int64MultiArray`` to fill (reused).
        dimension: The ``std_msgs/MultiArrayDimension`` class.
    """

    __slots__ = ('_pub', '_msg', '_dim', '_buf', '_n', 'seq')

    def __init__(self, publisher: Any, msg: Any, dimension: type) -> None:
        self._pub, self._msg, self._dim = publisher, msg, dimension
        self._buf = array('q', bytes(8 * WIDTH * BATCH))
        self._n = 0
        self.seq = 0

    def add(self, state_stamp: int, ref_stamp: int, held: int, flags: int, tau_hat_ns: int = AS_BUILT) -> None:
        """Log the command about to be published (``tau_hat_ns``: the predictor's delay, when estimation moved it)."""
        i = self._n * WIDTH
        b = self._buf
        b[i], b[i + 1], b[i + 2], b[i + 3], b[i + 4], b[i + 5] = (self.seq, state_stamp, ref_stamp, held, flags,
                                                                   tau_hat_ns)
        self.seq += 1
        self._n += 1
        if self._n == BATCH:
            self.flush()

    def flush(self) -> None:
        """Publish the rows not yet published (nothing if there are none)."""
        n = self._n
        if not n:
            return
        msg = self._msg
        msg.layout.dim = [self._dim(label='steps', size=n, stride=n * WIDTH),
                          self._dim(label=','.join(FIELDS), size=WIDTH, stride=WIDTH)]
        msg.data = self._buf[: n * WIDTH]
        self._n = 0
        self._pub.publish(msg)
