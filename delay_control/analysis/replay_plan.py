"""Which recorded inputs each recorded command came from, and what the node did for it (the replay's plan).

Step records when the bag has them, else the lockstep or the wall-clock pairing
(:func:`plan_inputs`); the plan codes are the core replay loop's (:mod:`delay_control.core.replay`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from delay_control import step_log
from delay_control.core.replay import P_CHECK, P_SKIP, P_STEP, P_ZERO

from .errors import AnalysisError
from .recording import Recording

#: The step records' topic in bags of ``run``.
STEP_INFO = step_log.RUN_TOPIC


@dataclass
class Plan:
    """Per command: the state and reference rows (-1: none), the loop's plan and held periods."""

    s_idx: np.ndarray
    r_idx: np.ndarray
    plan: np.ndarray
    held: np.ndarray
    source: str
    unreproduced: dict[str, int] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    #: Per command: the ``tau_hat`` the node had moved its window to, ns (-1: as built; step_log.TAU_HAT).
    tau_hat_ns: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))

    def __post_init__(self) -> None:
        """Every command's window as built unless the records say otherwise."""
        if self.tau_hat_ns.size != self.plan.size:
            self.tau_hat_ns = np.full(self.plan.size, step_log.AS_BUILT, dtype=np.int64)

    def skip(self, mask: np.ndarray, reason: str) -> None:
        """Leave the commands of ``mask`` (not yet left out) out, for ``reason``."""
        mask = mask & (self.plan != P_SKIP)
        n = int(mask.sum())
        if n:
            self.plan[mask] = P_SKIP
            self.unreproduced[reason] = self.unreproduced.get(reason, 0) + n


def step_records(rec: Recording) -> np.ndarray | None:
    """The controller's step records (:mod:`delay_control.step_log`), rows sorted by ``seq``; ``None``: none."""
    bag = rec.bag
    topic = next((t for t in (STEP_INFO, STEP_INFO.lstrip('/')) if t in bag.topics), None)
    if topic is None or not bag.topics[topic].message_count:
        return None
    tables = []
    for _, _, _, msg in bag.messages(topic):
        data = np.asarray(msg.data, dtype=np.int64)
        dims = list(msg.layout.dim)
        names = dims[1].label.split(',') if len(dims) == 2 else list(step_log.FIELDS)
        if names != list(step_log.FIELDS[:len(names)]) or data.size % len(names):
            raise AnalysisError(f'bag {rec.path}: {topic} rows are not of the fields {", ".join(step_log.FIELDS)}')
        rows = np.full((data.size // len(names), step_log.WIDTH), step_log.AS_BUILT, dtype=np.int64)
        rows[:, :len(names)] = data.reshape(-1, len(names))  # older records: without the fields added since
        tables.append(rows)
    table = np.concatenate(tables) if tables else np.zeros((0, step_log.WIDTH), dtype=np.int64)
    return table[np.argsort(table[:, step_log.SEQ], kind='stable')]


def _by_stamp(stamps: np.ndarray, ok: np.ndarray, want: np.ndarray) -> np.ndarray:
    """Row of ``stamps`` (among ``ok`` rows; the last of equal ones) equal to each of ``want``, -1 where none."""
    rows = np.flatnonzero(ok)
    order = rows[np.argsort(stamps[rows], kind='stable')]
    sorted_st = stamps[order]
    hit = np.searchsorted(sorted_st, want, side='right') - 1
    found = (hit >= 0) & (sorted_st[np.clip(hit, 0, None)] == want) if order.size else np.zeros(want.size, bool)
    return np.where(found, order[np.clip(hit, 0, None)] if order.size else -1, -1)


def _finite(series: Any) -> np.ndarray:
    return np.isfinite(series.position).all(axis=1) & np.isfinite(series.velocity).all(axis=1)


def plan_inputs(rec: Recording, lockstep: bool, use_records: bool = True) -> Plan:
    """Pair every command with its inputs and say what the node did for it.

    * Step records (``/predictor_controller/step_info``, :mod:`delay_control.step_log`, in
      every bag ``run`` records): command ``k`` was computed from the state and reference
      with the recorded stamps, after the recorded held periods (a late tick: the previous
      command entered the predictor window again), or was a zero sent without a step (it
      enters the window as zero, and the laws restart from rest at the next step).
    * Lockstep bags without them: the node steps once per joint_states message, in order,
      with the reference stamped like the state: command ``k`` is the ``k``-th state's (log
      times do not pair them).  A state that cannot be used or has no reference gave zero; a
      recorded zero where the law would command torque is such a fault (``P_CHECK``).
    * Wall-clock bags without them: the newest state and reference logged before each
      command; an approximation, said so in the notes.

    A command that cannot be recomputed (its state not in the bag, no step record for it,
    gains changed during the run) is left out (``P_SKIP``) and counted with its reason.
    """
    assert rec.command is not None and rec.reference is not None
    n = len(rec.command)
    st, ref = rec.states, rec.reference
    rec_zero = np.all(rec.command_columns(rec.command) == 0.0, axis=1)
    records = step_records(rec) if use_records else None
    if records is not None:
        return _from_records(rec, records, n)
    s_ok, r_ok = _finite(st), _finite(ref)
    if lockstep:
        out = Plan(np.full(n, -1), np.full(n, -1), np.full(n, P_STEP, dtype=np.int8), np.zeros(n, np.int64),
                    'lockstep: the k-th command from the k-th joint state, with the reference of its stamp')
        m = min(n, len(st))
        out.s_idx[:m] = np.arange(m)
        if len(st) != n:
            out.notes.append(f'{len(st)} joint states and {n} commands: paired in order from the first')
        out.skip(np.arange(n) >= m, 'no joint state recorded for it')
        have_s = (out.s_idx >= 0) & s_ok[np.clip(out.s_idx, 0, None)]
        out.r_idx = np.where(have_s, _by_stamp(ref.stamp, r_ok, st.stamp[np.clip(out.s_idx, 0, None)]), -1)
    else:
        c = rec.command.log_time
        out = Plan(np.full(n, -1), np.full(n, -1), np.full(n, P_STEP, dtype=np.int8), np.zeros(n, np.int64),
                    'wall clock without step records: the newest state and reference logged before each command')
        out.notes.append('the bag has no step records (/predictor_controller/step_info): which state and reference '
                         'each command came from, and the late ticks, are guessed from log times')
        for series, ok, idx in ((st, s_ok, out.s_idx), (ref, r_ok, out.r_idx)):
            rows = np.flatnonzero(ok)
            pos = np.searchsorted(series.log_time[rows], c, side='right') - 1
            idx[:] = np.where(pos >= 0, rows[np.clip(pos, 0, None)], -1) if rows.size else -1
    keep = out.plan != P_SKIP
    out.plan[keep & ((out.s_idx < 0) | (out.r_idx < 0))] = P_ZERO
    out.plan[keep & (out.plan == P_STEP) & rec_zero] = P_CHECK
    return out


def _from_records(rec: Recording, records: np.ndarray, n: int) -> Plan:
    assert rec.reference is not None
    st, ref = rec.states, rec.reference
    m = min(n, records.shape[0])
    seq = records[:m, step_log.SEQ]
    out = Plan(np.full(n, -1), np.full(n, -1), np.full(n, P_STEP, dtype=np.int8), np.zeros(n, np.int64),
                'step records: the state and reference stamps, held periods and zeros the controller logged')
    if records.shape[0] > n:
        out.notes.append(f'{records.shape[0]} step records and {n} commands: the last records have no command')
    out.skip(np.arange(n) >= m, 'no step record for it (the recording ended first)')
    row = np.full(n, -1)
    good = seq == np.arange(m)
    if not good.all():
        first = int(np.flatnonzero(~good)[0])
        out.skip(np.arange(n) >= first, 'step records missing from the bag at and after it')
    row[:m] = np.arange(m)
    rec_rows = records[np.clip(row, 0, None)]
    flags = rec_rows[:, step_log.FLAGS]
    out.held[:m] = rec_rows[:m, step_log.HELD]
    out.tau_hat_ns[:m] = rec_rows[:m, step_log.TAU_HAT]
    zero = (flags & step_log.ZERO) != 0
    rebuilt = np.flatnonzero((flags & step_log.REBUILT) != 0)
    if rebuilt.size:
        out.skip(np.arange(n) >= rebuilt[0], 'the controller was rebuilt by a parameter change (new values not '
                 'in the bag) at or before it')
    out.plan[(out.plan != P_SKIP) & zero] = P_ZERO
    stepped = out.plan == P_STEP
    out.s_idx = np.where(stepped, _by_stamp(st.stamp, _finite(st), rec_rows[:, step_log.STATE_STAMP]), -1)
    out.r_idx = np.where(stepped, _by_stamp(ref.stamp, _finite(ref), rec_rows[:, step_log.REF_STAMP]), -1)
    out.skip(stepped & (out.s_idx < 0), 'its joint state is not in the bag')
    out.skip(stepped & (out.r_idx < 0), 'its reference is not in the bag')
    return out
