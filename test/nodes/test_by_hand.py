"""The nodes started by hand (as ``ros2 run`` starts them, default parameters) close the loop, in every shape:
the four executables, ``loop`` (all in one process), and the plant beside ``loop --without plant_sim``."""

from __future__ import annotations

import pytest

from delay_control.testing.probe import COUNTED, by_hand, processes


@pytest.mark.parametrize('shape', ['node', 'one', 'control'])
def test_the_loop_started_by_hand_closes(tmp_path, shape: str) -> None:
    r = by_hand(3.0, realtime=False, logs=tmp_path / 'logs', shape=shape)
    assert set(r.logs) == set(processes(shape))
    logs = '\n'.join(f'--- {n}\n' + p.read_text(errors='replace')[-2000:] for n, p in r.logs.items())
    assert len(r.windows) == 3
    states, commands, relayed = COUNTED
    for w in r.windows[1:]:  # the first window holds the start-up
        assert w['counts'][states] > 0 and w['counts'][commands] > 0 and w['counts'][relayed] > 0, (r.windows, logs)
    assert r.ratio_min > 0 and r.ratio_median > 0
    assert r.controller, 'no diagnostics from the controller:\n' + logs
    assert not r.aborted, (r.controller, logs)
    assert r.controller.get('sched_policy') == 'other'  # the suite keeps nodes off real time
    assert r.exit_codes == dict.fromkeys(r.logs, 0), (r.exit_codes, logs)  # each stopped by its SIGINT
