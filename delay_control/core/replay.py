"""The replay loop: one controller stepped again over recorded inputs, by a plan made from the recording.

:mod:`delay_control.analysis.replay` pairs each recorded command with the inputs and the
rule the node followed for it (the plan, ``P_*``); this loop applies the node's rules
(:mod:`delay_control.nodes.predictor_controller`): held periods, a zero sent without a
step, the restart from rest after one, the rebuild when a stamp goes back.  It is a
kernel (C under the native backend), as a long run replays a million steps.  The plan
and status codes are declared here once; the C header is generated from them.
"""

from __future__ import annotations

import numpy as np

from delay_control.core.backend import kernel
from delay_control.core.controllers import hold_periods, law_step, set_window
from delay_control.core.delay_line import ring_get
from delay_control.core.laws import RESTART_SLOTS, S_COUNT

#: What the loop does for each command (its ``plan``).
P_SKIP, P_ZERO, P_STEP, P_CHECK, P_RESET = range(-1, 4)
#: Status of each command after the loop.
NO_INPUT, COMPUTED, FAULT_ZERO, NOT_REPRODUCED = range(4)


@kernel
def replay_loop(  # type: ignore[no-untyped-def]
    g: np.ndarray, s: np.ndarray, hist: np.ndarray, s_bak: np.ndarray, hist_bak: np.ndarray, h: float,
    stamps: np.ndarray, q: np.ndarray, dq: np.ndarray, qr: np.ndarray, dqr: np.ndarray, plan: np.ndarray,
    held: np.ndarray, dhat: np.ndarray, fhat: np.ndarray, out: np.ndarray, status: np.ndarray,
):
    """Step the controller once per recorded command by its ``plan``; returns the rebuilds.

    ``held[i]`` periods of the last command are held first.  ``P_ZERO``: the node sent
    zero without stepping; ``P_STEP``: a step; ``P_CHECK``: a step, unless it commands
    torque (the recording has zero there): then a ``P_ZERO``; ``P_RESET``: a step on a
    rebuilt controller; ``P_SKIP``: not reproduced (NaN, the state is left as is).
    The core's time is the stamp less the first stepped one's, as in the node.
    ``dhat[i] >= 0``: the node had moved ``tau_hat`` to ``(dhat[i] + fhat[i]) h`` before the step
    (``set_window``, estimation on); ``-1``: the window stays as built.
    ``g``, ``s``, ``hist``: one controller's rows (``Controller.gains[0]`` ...);
    ``s_bak``, ``hist_bak``: scratch of their shapes; ``out``, ``status``: written.
    """
    resets = 0
    faulted = False
    never = np.int64(-(2**62))
    last = never
    tb = never
    for i in range(stamps.size):
        if held[i] > 0:
            a, b = ring_get(hist, s[S_COUNT:], 0)
            hold_periods(g, s, hist, held[i], a, b)
        p = plan[i]
        if p == P_SKIP:
            out[i, 0] = np.nan
            out[i, 1] = np.nan
            status[i] = NOT_REPRODUCED
            continue
        if p == P_CHECK:
            s_bak[:] = s
            hist_bak[:] = hist
        was_resets = resets
        if p != P_ZERO:
            if p == P_RESET or stamps[i] < last:
                s[:] = 0.0
                hist[:] = 0.0
                if last > never:
                    resets += 1
                faulted = False
            if faulted:  # Controller.restart
                for j in RESTART_SLOTS:
                    s[j] = 0.0
            if dhat[i] >= 0:
                set_window(g, s, hist, dhat[i], fhat[i])
            t0 = stamps[i] if tb == never else tb
            t = (stamps[i] - t0) * 1e-9
            u1, u2 = law_step(g, s, hist, h, t, q[i, 0], q[i, 1], dq[i, 0], dq[i, 1], qr[i, 0], qr[i, 1],
                              dqr[i, 0], dqr[i, 1])
            if p != P_CHECK or (u1 == 0.0 and u2 == 0.0):
                out[i, 0] = u1
                out[i, 1] = u2
                status[i] = COMPUTED
                faulted = False
                last = stamps[i]
                tb = t0
                continue
            s[:] = s_bak  # the node did not step: a zero (P_CHECK)
            hist[:] = hist_bak
            resets = was_resets
        hold_periods(g, s, hist, 1, 0.0, 0.0)
        out[i, 0] = 0.0
        out[i, 1] = 0.0
        status[i] = NO_INPUT if last == never else FAULT_ZERO
        faulted = True
    return resets
