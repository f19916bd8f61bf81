"""The age of the command in effect at the arm, from stamps: what the plant applied, and how old it was."""

from __future__ import annotations

import numpy as np

from delay_control.analysis.metrics import command_age, first_applied, windowed
from delay_control.run.summary import delay_agreement

MS = 1_000_000
N, D = 5000, 52  # states at 1 kHz; each command applied D samples after the state it was computed from


def _loop(stall: range = range(0)) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A plant that applies command k at state k + D, except that commands in ``stall`` never arrive."""
    rng = np.random.default_rng(1)
    stamps = np.arange(N, dtype=np.int64) * MS
    commands = rng.normal(size=(N, 2))
    computed = stamps.copy()  # command k from state k
    effort = np.zeros((N, 2))
    last = np.zeros(2)
    for j in range(N):
        k = j - D
        if k >= 0 and k not in stall:
            last = commands[k]
        effort[j] = last  # held until a newer command comes
    return stamps, effort, commands, computed


def test_every_applied_command_is_found_where_it_took_effect() -> None:
    stamps, effort, commands, computed = _loop()
    at = first_applied(commands, effort, np.searchsorted(stamps, computed))
    assert np.array_equal(at[: N - D], np.arange(N - D) + D) and (at[N - D:] == -1).all()
    t, age, applied = command_age(stamps, effort, commands, computed)
    assert applied == N - D and np.array_equal(age, np.full(N - D, float(D)))
    assert t[0] == D * MS


def test_a_stall_ages_the_held_command_as_the_arm_got_it() -> None:
    stamps, effort, commands, computed = _loop(stall=range(2000, 2030))
    t, age, applied = command_age(stamps, effort, commands, computed)
    assert applied == N - D - 30
    held = (t >= (2000 + D) * MS) & (t < (2030 + D) * MS)
    # command 1999 stays in effect for 31 states: 52, 53, ... 82 ms old
    assert np.array_equal(age[held], D + 1 + np.arange(30.0)) and age[~held].max() == D
    worst = max(windowed(t, age), key=lambda w: w['p99_ms'])
    assert worst['max_ms'] == D + 30 and worst['t_s'] == 2.0
    # the relay's own hold was 50 ms throughout: the summary says the rest came from outside it
    arm = {'p50_ms': float(np.median(age)), 'windows': windowed(t, age)}
    verdict = delay_agreement({'mean_ms': 50.0, 'p99_ms': 50.2, 'max_ms': 50.4}, arm)
    assert 'older commands than the relay held' in verdict['verdict'] and verdict['at_s'] == 2.0
    calm = command_age(*_loop())
    arm = {'p50_ms': D, 'windows': windowed(calm[0], calm[1])}
    assert delay_agreement({'mean_ms': 50.0, 'p99_ms': 50.2, 'max_ms': 50.4}, arm)['verdict'].startswith('agree')
    late_relay = delay_agreement({'mean_ms': 50.0, 'p99_ms': 80.0, 'max_ms': 90.0}, arm)['verdict']
    assert 'does not reach the arm' in late_relay


def test_zero_and_repeated_commands_are_not_matched() -> None:
    effort = np.array([[0.0, 0.0], [1.0, 2.0], [1.0, 2.0], [3.0, 4.0]])
    commands = np.array([[0.0, 0.0], [1.0, 2.0], [1.0, 2.0], [3.0, 4.0], [5.0, 6.0]])
    at = first_applied(commands, effort, np.zeros(5, dtype=np.int64))
    assert at.tolist() == [-1, 1, -1, 3, -1]
