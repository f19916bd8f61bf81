"""A node's work off the loop's thread: what a 1 kHz tick must not wait behind.

controller_manager keeps its real-time loop to the controllers' updates and publishes its
diagnostics from another thread; so does a :class:`Worker` for a node of this package (the
statistics, text and serialization of its diagnostics, the generator's next chunk of the
trajectory).  The loop's thread hands it work with :meth:`Worker.submit`; it runs in order, one
item at a time.  It needs the GIL: :func:`delay_control.realtime.short_gil_switch` bounds what the
loop's thread then waits for it (at Python's default switch interval, up to 5 ms).
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable
from typing import Any

from delay_control import realtime


class Worker:
    """One thread running the work submitted to it, in order.

    ``on_error(text)`` is told of work that raised (the thread goes on with the next one).  The
    thread is made at once, so a node made before its process applies real time gets it too
    (:func:`delay_control.realtime.apply` covers the threads a process has).
    """

    def __init__(self, name: str, on_error: Callable[[str], None]) -> None:
        self._on_error = on_error
        self._work: queue.Queue[tuple[Callable[..., Any], tuple[Any, ...]] | None] = queue.Queue()
        self._closed = False
        realtime.short_gil_switch()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def submit(self, fn: Callable[..., Any], *args: Any) -> bool:
        """Run ``fn(*args)`` in the thread, after what was submitted before (False once closed: not run)."""
        if self._closed:
            return False
        self._work.put((fn, args))
        return True

    def join(self) -> None:
        """Wait until what was submitted so far has run."""
        if not self._closed:
            self._work.join()

    def close(self) -> None:
        """Run what was submitted, then end the thread (before what the work uses is destroyed)."""
        if not self._closed:
            self._closed = True
            self._work.put(None)
            self._thread.join(timeout=5.0)

    def _run(self) -> None:
        while (item := self._work.get()) is not None:
            fn, args = item
            try:
                fn(*args)
            except Exception as err:  # noqa: BLE001 - the failure is said, the thread serves the next one
                self._on_error(f'{getattr(fn, "__qualname__", fn)}: {type(err).__name__}: {err}')
            finally:
                self._work.task_done()
        self._work.task_done()
