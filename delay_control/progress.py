"""Progress of long work on stderr, one small reusable piece for every command.

A terminal gets one live line (done/total, percent, elapsed and remaining time, rate, the caller's
fields), redrawn at most every TTY_INTERVAL s; a file or pipe gets a whole line every LOG_INTERVAL s,
so logs stay readable; ``quiet`` prints nothing.  stdout, the command's result, is never touched.
Not tqdm: its non-terminal output is the same carriage-return line (one endless line in a log), and
the line must carry fields of our own.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from typing import IO, Any

TTY_INTERVAL = 0.2
LOG_INTERVAL = 5.0


def _duration(s: float) -> str:
    if not math.isfinite(s):
        return '?'
    s = int(round(s))
    return f'{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}' if s >= 3600 else f'{s // 60}:{s % 60:02d}'


def _count(x: float) -> str:
    for div, suffix in ((1e9, 'G'), (1e6, 'M'), (1e3, 'k')):
        if abs(x) >= div:
            return f'{x / div:.3g}{suffix}'
    return f'{x:.3g}' if x != int(x) else str(int(x))


class Progress:
    """A progress report of one task (see the module doc); a context manager.

    Args:
        what: What is being done, the line's first word(s).
        total: Units of work in all (``None``: unknown, no percent or remaining time).
        unit: Name of a unit (``msgs``, ``steps``, ``cells``).
        stream: Where to write (default ``sys.stderr``).
        quiet: Write nothing.
        tty: Draw a live line (default: whether ``stream`` is a terminal).
        interval: Seconds between lines (default: TTY_INTERVAL on a terminal, LOG_INTERVAL else).
        clock: Monotonic time source, s (passed in for tests).
    """

    def __init__(self, what: str, total: float | None = None, unit: str = '', *, stream: IO[str] | None = None,
                 quiet: bool = False, tty: bool | None = None, interval: float | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.what, self.total, self.unit = what, total, unit
        self.stream = sys.stderr if stream is None else stream
        self.quiet = quiet
        self.tty = bool(getattr(self.stream, 'isatty', lambda: False)()) if tty is None else tty
        self.interval = interval if interval is not None else (TTY_INTERVAL if self.tty else LOG_INTERVAL)
        self.clock = clock
        self.start = clock()
        self.done = 0.0
        self.fields: dict[str, Any] = {}
        self._last = self.start
        self._drawn = False
        self._shown: float | None = None

    def update(self, n: float = 1, **fields: Any) -> None:
        """Add ``n`` units of work done; ``fields`` (name=value) are shown after the rate."""
        self.set(self.done + n, **fields)

    def set(self, done: float, **fields: Any) -> None:
        """Set the work done so far."""
        self.done = done
        self.fields.update(fields)
        now = self.clock()
        if now - self._last >= self.interval:
            self._last = now
            self._emit(now)

    def line(self, now: float | None = None) -> str:
        """The progress line as it would be printed now."""
        now = self.clock() if now is None else now
        elapsed = now - self.start
        rate = self.done / elapsed if elapsed > 0 else math.nan
        unit = f' {self.unit}' if self.unit else ''
        if self.total:
            left = (self.total - self.done) / rate if rate > 0 else math.inf
            head = (f'{_count(self.done)}/{_count(self.total)}{unit} ({100 * self.done / self.total:.0f} %), '
                    f'{_duration(elapsed)} elapsed, {_duration(left)} left')
        else:
            head = f'{_count(self.done)}{unit}, {_duration(elapsed)} elapsed'
        parts = [head, f'{_count(rate)}{unit}/s' if math.isfinite(rate) else '']
        parts += [f'{k} {v}' for k, v in self.fields.items()]
        return f'{self.what}: ' + ', '.join(p for p in parts if p)

    def _emit(self, now: float) -> None:
        if self.quiet:
            return
        self._shown = self.done
        if self.tty:
            self.stream.write('\r' + self.line(now) + '\x1b[K')
            self._drawn = True
        else:
            self.stream.write(self.line(now) + '\n')
        self.stream.flush()

    def close(self, *, final: bool = True) -> None:
        """End the live line (a terminal keeps the last state on its own line).

        A log gets the final state as a last line unless its last line showed it already
        (so work shorter than one interval still leaves one line); not when the work
        failed (``final=False``): its error is then the last line.
        """
        if self.quiet:
            return
        if self._drawn:
            self.stream.write('\r' + self.line() + '\x1b[K\n')
            self._drawn = False
        elif final and not self.tty and self._shown != self.done:
            self.stream.write(self.line() + '\n')
            self._shown = self.done
        else:
            return
        self.stream.flush()

    def __enter__(self) -> Progress:
        """Return self."""
        return self

    def __exit__(self, exc_type: object, *exc: object) -> None:
        """Close the line (no final log line when the work raised)."""
        self.close(final=exc_type is None)
