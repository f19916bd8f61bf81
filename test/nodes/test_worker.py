"""A node's worker: the work a 1 kHz tick must not wait behind, run in order on a thread of its own."""

from __future__ import annotations

import sys
import threading
import time

from delay_control import realtime
from delay_control.nodes.worker import Worker


def test_work_runs_in_order_on_another_thread_and_join_waits_for_it() -> None:
    errors: list[str] = []
    worker = Worker('test_worker', errors.append)
    done: list[tuple[int, int]] = []
    for i in range(200):
        assert worker.submit(lambda i=i: done.append((i, threading.get_ident())))
    worker.join()
    assert [i for i, _ in done] == list(range(200))
    assert {ident for _, ident in done} != {threading.get_ident()} and len({ident for _, ident in done}) == 1
    assert errors == []
    assert sys.getswitchinterval() <= realtime.GIL_SWITCH_S  # the loop's thread waits at most this for the GIL
    worker.close()


def test_a_failure_is_told_and_the_next_work_still_runs() -> None:
    errors: list[str] = []
    worker = Worker('test_worker', errors.append)
    done: list[int] = []

    def broken() -> None:
        raise ValueError('no figures')

    worker.submit(broken)
    worker.submit(done.append, 7)
    worker.join()
    assert done == [7]
    assert len(errors) == 1 and 'broken' in errors[0] and 'ValueError: no figures' in errors[0]
    worker.close()


def test_close_runs_what_was_submitted_then_refuses_more() -> None:
    worker = Worker('test_worker', [].append)
    done: list[int] = []
    worker.submit(time.sleep, 0.2)
    worker.submit(done.append, 1)
    worker.close()
    assert done == [1]  # run before the thread ended
    assert worker.submit(done.append, 2) is False
    worker.join()  # closed: returns at once
    assert done == [1]
