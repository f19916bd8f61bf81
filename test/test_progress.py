"""delay_control.progress: what a long command shows on stderr (time passed in)."""

from __future__ import annotations

import io

from delay_control.progress import Progress


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_a_log_gets_a_whole_line_every_interval() -> None:
    out, clock = io.StringIO(), Clock()
    with Progress('report bag', total=1000, unit='msgs', stream=out, tty=False, clock=clock) as p:
        for _ in range(10):
            clock.t += 1.0
            p.update(100)
    lines = out.getvalue().splitlines()
    assert len(lines) == 2 and '\r' not in out.getvalue()  # at 5 s and 10 s
    assert lines[0] == 'report bag: 500/1k msgs (50 %), 0:05 elapsed, 0:05 left, 100 msgs/s'
    assert lines[1].startswith('report bag: 1k/1k msgs (100 %), 0:10 elapsed, 0:00 left')


def test_a_terminal_gets_one_live_line_with_extra_fields() -> None:
    out, clock = io.StringIO(), Clock()
    with Progress('run', total=20_000, unit='steps', stream=out, tty=True, clock=clock) as p:
        for _ in range(4):
            clock.t += 0.25
            p.update(250, missed=0, rms='0.23 deg')
    text = out.getvalue()
    assert text.count('\r') == 5 and text.endswith('\x1b[K\n')  # four redraws, then the final line
    assert 'run: 1k/20k steps (5 %), 0:01 elapsed, 0:19 left, 1k steps/s, missed 0, rms 0.23 deg' in text


def test_quiet_prints_nothing() -> None:
    out, clock = io.StringIO(), Clock()
    with Progress('x', total=10, stream=out, tty=True, quiet=True, clock=clock) as p:
        clock.t += 10
        p.update(5)
    assert out.getvalue() == ''


def test_a_log_gets_the_final_state_once_even_when_work_is_short() -> None:
    out, clock = io.StringIO(), Clock()
    with Progress('sweep', total=24, unit='cells', stream=out, tty=False, clock=clock) as p:
        clock.t += 1.0
        p.update(24)
    assert out.getvalue() == 'sweep: 24/24 cells (100 %), 0:01 elapsed, 0:00 left, 24 cells/s\n'
    out, clock = io.StringIO(), Clock()
    with Progress('sweep', total=24, unit='cells', stream=out, tty=False, clock=clock) as p:
        clock.t += 6.0
        p.update(24)  # shown at once (past the interval): not again at the end
    assert out.getvalue().count('\n') == 1


def test_work_that_fails_leaves_no_final_log_line() -> None:
    out, clock = io.StringIO(), Clock()
    try:
        with Progress('report', total=10, stream=out, tty=False, clock=clock) as p:
            clock.t += 1
            p.update(5)
            raise ValueError('bad bag')
    except ValueError:
        pass
    assert out.getvalue() == ''  # the error is the one line the user sees
