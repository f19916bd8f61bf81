"""The wall-clock delay relay's release: each held message published at its due time, in order.

:class:`NativeRelease` (``_release.c``, built by ``setup.py`` beside this module) sleeps and
publishes from a thread of its own that never takes Python's GIL: it calls rcl's
``rcl_publish_serialized_message`` on the publisher rclpy made.  A Python release thread must
win the GIL from the executor's thread for every message, and the composed loop's callbacks
hold it most of the time: the releases came milliseconds late, and each hand-over stalled those
callbacks in turn (README, *Process shapes*).  :class:`ThreadRelease` is the same release in
Python, for an install without the library (no C compiler).  :func:`make` picks.

Both take serialized messages, count what they publish on the :class:`~delay_control.nodes.gate.CountedPublisher`
(so a run's stop reply has the exact count), and keep each release's hold time for the relay's
diagnostics until :meth:`Release.collect`.
"""

from __future__ import annotations

import ctypes
import functools
import os
import threading
import time
from array import array
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from delay_control import realtime
from delay_control.core import _native

_I = ctypes.c_int64
_P = ctypes.c_void_p
_N = ctypes.c_size_t
#: Releases whose hold times are kept between two collections (a minute at 1 kHz; the relay collects every second).
OUTCOMES = 1 << 16


@dataclass
class Released:
    """What a release did since the last :meth:`Release.collect`."""

    held: Sequence[int] = field(default_factory=list)  # arrival to publication, ns
    errors: Sequence[int] = field(default_factory=list)  # hold time minus the message's delay, ns
    failed: int = 0  # publications rcl refused (the node being destroyed)


class Release(Protocol):
    """What the relay asks of a release."""

    kind: str

    def put(self, due: int, arrival: int, delay: int, data: bytes, capacity: int) -> bool:
        """Hold ``data`` until ``due`` (ns, the release's clock); False when ``capacity`` are held, or halted."""

    def collect(self) -> Released:
        """The releases since the last call."""

    @property
    def buffered(self) -> int:
        """Messages held now."""

    def halt(self) -> None:
        """Publish nothing more; returns once no publication is under way."""

    def close(self) -> None:
        """Halt and end the thread (before the publisher is destroyed)."""


def library_path() -> Path | None:
    """The built library beside this module, or ``None``."""
    return _native.library_path('_release', __file__)


def _load() -> ctypes.CDLL | None:
    """The library's functions: the short ones keep the GIL, the two that wait for a publication give it up."""
    path = library_path()
    if path is None:
        return None
    lib = ctypes.PyDLL(os.fspath(path))
    lib.dc_release_new.restype = _P
    lib.dc_release_new.argtypes = [_P, _P, _N, _N]
    lib.dc_release_put.restype = ctypes.c_int
    lib.dc_release_put.argtypes = [_P, _I, _I, _I, ctypes.c_char_p, _N, _N]
    lib.dc_release_drain.restype = _N
    lib.dc_release_drain.argtypes = [_P, _P, _P, _N, _P]
    waiting = ctypes.CDLL(os.fspath(path))
    for name in ('dc_release_halt', 'dc_release_free'):
        fn = getattr(waiting, name)
        fn.restype = None
        fn.argtypes = [_P]
        setattr(lib, name, fn)
    return lib


def rcl_publish_serialized() -> int | None:
    """The address of ``rcl_publish_serialized_message`` in the librcl rclpy loaded (none other), or ``None``."""
    try:
        lib = ctypes.CDLL('librcl.so', mode=os.RTLD_NOLOAD | os.RTLD_LAZY)
        return ctypes.cast(lib.rcl_publish_serialized_message, _P).value
    except (OSError, AttributeError):
        return None


@functools.cache
def library() -> ctypes.CDLL | None:
    """The built library, loaded once; ``None`` where it is not built."""
    return _load()


class NativeRelease:
    """The release in C (``_release.c``): its thread publishes with rcl on ``counted``'s rclpy publisher."""

    kind = 'native'

    def __init__(self, counted: Any, lib: ctypes.CDLL, publish: int) -> None:
        self._lib, self._counted = lib, counted
        self._handle = lib.dc_release_new(publish, counted.handle.pointer, 256, OUTCOMES)
        if not self._handle:
            raise MemoryError('delay relay: cannot start the release thread')
        self._held = (_I * OUTCOMES)()
        self._errors = (_I * OUTCOMES)()
        self._totals = (_I * 4)()
        self._released = self._failed = 0

    def put(self, due: int, arrival: int, delay: int, data: bytes, capacity: int) -> bool:
        rc = self._lib.dc_release_put(self._handle, due, arrival, delay, data, len(data), capacity)
        if rc == -2:
            raise MemoryError('delay relay: no memory for a held message')
        return rc == 0

    def _drain(self, most: int) -> int:
        return self._lib.dc_release_drain(self._handle, self._held, self._errors, most, self._totals)

    def collect(self) -> Released:
        if not self._handle:
            return Released()
        n = self._drain(OUTCOMES)
        released, failed = int(self._totals[0]), int(self._totals[1])
        self._counted.count += released - self._released
        out = Released(_first(self._held, n), _first(self._errors, n), failed - self._failed)
        self._released, self._failed = released, failed
        return out

    @property
    def buffered(self) -> int:
        if not self._handle:
            return 0
        self._drain(0)
        return int(self._totals[2])

    def halt(self) -> None:
        if self._handle:
            self._lib.dc_release_halt(self._handle)

    def close(self) -> None:
        if self._handle:
            self._lib.dc_release_free(self._handle)
            self._handle = None


def _first(values: ctypes.Array[Any], n: int) -> array[int]:
    """The first ``n`` of a C array of int64, copied as bytes (slicing it makes 1000 ints: 60 us, against 5)."""
    out = array('q')
    out.frombytes(memoryview(values).cast('B')[:n * 8])
    return out


class ThreadRelease:
    """The release in Python: a thread that sleeps to each due time (and must take the GIL to publish).

    ``now``: the clock the due times are on, ns (the node's: ROS time too).
    """

    kind = 'thread'

    def __init__(self, counted: Any, now: Callable[[], int] = time.time_ns) -> None:
        self._counted, self._now = counted, now
        self._cv = threading.Condition()
        self._queue: deque[tuple[int, int, int, bytes]] = deque()
        self._out = Released()
        self._halted = self._stop = False
        # the thread must get the GIL when its time comes, not after Python's default 5 ms switch
        # interval while the executor's thread runs callbacks
        realtime.short_gil_switch()
        self._thread = threading.Thread(target=self._loop, name='delay_relay_release', daemon=True)
        self._thread.start()

    def put(self, due: int, arrival: int, delay: int, data: bytes, capacity: int) -> bool:
        with self._cv:
            if self._halted or len(self._queue) >= capacity:
                return False
            self._queue.append((due, arrival, delay, data))
            if len(self._queue) == 1:  # a new head: the thread sleeps until it
                self._cv.notify()
        return True

    def collect(self) -> Released:
        with self._cv:
            out, self._out = self._out, Released()
        return out

    @property
    def buffered(self) -> int:
        return len(self._queue)

    def _loop(self) -> None:
        realtime.name_this_thread('dc_loop_release')  # a thread of the loop (realtime.LOOP_THREAD_PREFIX)
        q = self._queue
        with self._cv:
            while not self._stop:
                if self._halted or not q:
                    self._cv.wait(0.1)
                    continue
                wait = q[0][0] - self._now()
                if wait > 0:
                    self._cv.wait(min(wait * 1e-9, 0.01))
                    continue
                _, arrival, delay, data = q.popleft()
                try:
                    self._counted.publish(data)
                except Exception:  # noqa: BLE001 - rcl refused it (the node being destroyed)
                    self._out.failed += 1
                    continue
                held = self._now() - arrival
                self._out.held.append(held)
                self._out.errors.append(held - delay)

    def halt(self) -> None:
        with self._cv:
            self._halted = True

    def close(self) -> None:
        with self._cv:
            self._halted = self._stop = True
            self._cv.notify()
        self._thread.join(timeout=2.0)


def make(counted: Any, now: Callable[[], int] = time.time_ns) -> Release:
    """The native release where the library is built, rclpy's librcl is found and the clock is the system's.

    Else the Python thread, on ``now``: the C thread sleeps on the system clock (CLOCK_REALTIME),
    so a node on ROS time (``use_sim_time``) releases on its own clock, in Python.
    """
    lib, publish = library(), rcl_publish_serialized()
    if now is time.time_ns and lib is not None and publish is not None and hasattr(counted.handle, 'pointer'):
        return NativeRelease(counted, lib, publish)
    return ThreadRelease(counted, now)
