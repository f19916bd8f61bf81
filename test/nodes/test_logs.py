"""Throttled log lines: the first at once, then at most one per period per key, the logger untouched meanwhile."""

from __future__ import annotations

import rclpy.logging

from delay_control.nodes import logs


class _Logger:
    def __init__(self) -> None:
        self.lines: list[tuple[str, str]] = []

    def warning(self, text: str) -> None:
        self.lines.append(('warning', text))

    def error(self, text: str) -> None:
        self.lines.append(('error', text))


def test_a_line_is_logged_once_per_period_per_key(monkeypatch) -> None:
    clock = [10_000_000_000]
    monkeypatch.setattr(logs.time, 'monotonic_ns', lambda: clock[0])
    logger = _Logger()
    throttled = logs.Throttled(logger, 2.0)
    assert throttled('warning', 'stale', 'a') is True  # the first at once
    clock[0] += 1_999_999_999
    assert throttled('warning', 'stale', 'b') is False  # within the period: the logger is not called
    assert throttled('error', 'other', 'c') is True  # another key has its own period
    clock[0] += 1
    assert throttled('warning', 'stale', 'd') is True  # the period is over
    assert logger.lines == [('warning', 'a'), ('error', 'c'), ('warning', 'd')]


def test_levels_mix_on_an_rclpy_logger() -> None:
    """rclpy refuses a change of severity at one call site: warnings and errors through one Throttled still log."""
    throttled = logs.Throttled(rclpy.logging.get_logger('test_logs'), 0.0)
    for level in ('warning', 'error', 'info', 'warning'):
        assert throttled(level, 'a line', f'{level} line') is True
