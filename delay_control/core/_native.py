"""The compiled kernels (``_kernels.c``), loaded with ctypes, behind the Python signatures.

``setup.py`` builds the library beside this file when a C compiler is at hand (optional:
without one the core runs its kernels with numba or as plain Python).  It has no Python
API: this module declares its functions, refuses a library built with other constants than
the core's, and wraps each function in one with the exact signature of the Python kernel it
replaces.  The wrappers check what ctypes cannot (C-contiguous arrays of the right dtype and
shape, else :class:`~delay_control.core.errors.InputError`): a wrong array must never become
a wild pointer.
"""

from __future__ import annotations

import ctypes
import importlib.machinery
import math
import os
import threading
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from concurrent.futures import ThreadPoolExecutor, wait
from pathlib import Path
from typing import Any

import numpy as np

from delay_control.core import layout_header
from delay_control.core.errors import InputError

ABI = 7

_D = ctypes.c_double
_I = ctypes.c_int64
_P = ctypes.c_void_p


class Pair(ctypes.Structure):
    """The ``(a, b)`` pair the C functions return by value."""

    _fields_ = [('a', _D), ('b', _D)]


def library_path(name: str = '_kernels', beside: str | Path = __file__) -> Path | None:
    """The built ctypes library ``name`` beside the module file ``beside`` (default: these kernels), or ``None``."""
    for suffix in importlib.machinery.EXTENSION_SUFFIXES:
        path = Path(beside).with_name(name + suffix)
        if path.is_file():
            return path
    return None


def load(path: Path | None = None) -> ctypes.CDLL | None:
    """Load the library and declare its functions; ``None`` when it is not built.

    Raises:
        OSError: The file exists but does not load, or its layout differs from this module's.

    """
    path = path or library_path()
    if path is None:
        return None
    lib = ctypes.CDLL(os.fspath(path))
    if not hasattr(lib, 'dc_layout_size'):
        raise OSError(f'{path}: kernels of an older ABI (no dc_layout_size), this module expects {ABI}; '
                      'rebuild the package')
    lib.dc_layout_size.argtypes = []
    lib.dc_layout_size.restype = _I
    lib.dc_layout_name.argtypes = [_I]
    lib.dc_layout_name.restype = ctypes.c_char_p
    lib.dc_layout_value.argtypes = [_I]
    lib.dc_layout_value.restype = _I
    lib.dc_rk4_hold.argtypes = [_P, _P, _P, _D, _D, _D, _D, _I]
    lib.dc_rk4_hold.restype = None
    lib.dc_advance.argtypes = [_P, _P, _P, _D, _D, _D, _D, _D, _D, _D, _I]
    lib.dc_advance.restype = None
    lib.dc_law_step.argtypes = [_P, _P, _P, _I, _D, _D, _D, _D, _D, _D, _D, _D, _D, _D]
    lib.dc_law_step.restype = Pair
    lib.dc_run_one.argtypes = [_I, _I, _P, _P, _P, _P, _P, _P, _P, _P, _I, _P, _P, _I, _P, _P, _D, _I, _I, _P, _I, _P,
                               _P, _P, _P, _I]
    lib.dc_run_one.restype = None
    lib.dc_set_window.argtypes = [_P, _P, _P, _I, _I, _D]
    lib.dc_set_window.restype = None
    lib.dc_replay_loop.argtypes = [_P, _P, _P, _P, _P, _I, _D, _I, _P, _P, _P, _P, _P, _P, _P, _P, _P, _P, _P]
    lib.dc_replay_loop.restype = _I
    lib.dc_estimator_push.argtypes = [_P, _P, _P, _D, _D, _D, _D, _I]
    lib.dc_estimator_push.restype = _I
    lib.dc_estimator_estimate.argtypes = [_P, _P, _P]
    lib.dc_estimator_estimate.restype = _I
    lib.dc_estimator_step.argtypes = [_P, _P, _P, _D, _D, _D, _D, _I, _I, _D]
    lib.dc_estimator_step.restype = _I
    lib.dc_run_auto.argtypes = [_I, _P, _P, _P, _P, _P, _P, _P, _P, _I, _P, _P, _I, _I, _D, _P, _I, _P, _D, _I, _P,
                                _P, _P, _P, _P, _P, _P, _P, _I, _I, _D]
    lib.dc_run_auto.restype = _I
    got = layout(lib)
    if got.get('ABI') != ABI:
        raise OSError(f'{path}: kernel ABI {got.get("ABI")}, this module expects {ABI}; rebuild the package')
    # the constants the library was compiled with must be the core's (laws.py, replay.py), no more, no less
    want, built = layout_header.layout(), {k: v for k, v in got.items() if layout_header.generated(k)}
    if built != want:
        bad = sorted(k for k in want.keys() | built.keys() if want.get(k) != built.get(k))
        raise OSError(f'compiled kernels {path} disagree with delay_control/core on {", ".join(bad)}; '
                      'rebuild the package')
    return lib


def layout(lib: ctypes.CDLL) -> dict[str, int]:
    """Return the library's constants by name (the layout of the rows it reads, its codes, ``ABI``)."""
    return {lib.dc_layout_name(i).decode(): int(lib.dc_layout_value(i)) for i in range(lib.dc_layout_size())}


def check_layout(lib: ctypes.CDLL, names: Mapping[str, Any], where: str) -> None:
    """Raise OSError when a constant in ``names`` differs from the library's (a kernel module's, at decoration)."""
    got = layout(lib)
    bad = [k for k, v in names.items() if k in got and isinstance(v, int) and v != got[k]]
    if bad:
        raise OSError(f'compiled kernels disagree with {where} on {", ".join(bad)}; rebuild the package')


def _ptr(arr: np.ndarray, name: str, dtype: type = np.float64, shape: tuple[int | None, ...] | None = None) -> int:
    if not isinstance(arr, np.ndarray) or arr.dtype != dtype or not arr.flags.c_contiguous:
        got = f'{arr.dtype}, contiguous={arr.flags.c_contiguous}' if isinstance(arr, np.ndarray) else type(arr).__name__
        raise InputError(f'{name} must be a C-contiguous {np.dtype(dtype).name} array, got {got}')
    if not arr.flags.writeable and name in _WRITTEN:
        raise InputError(f'{name} must be writeable')
    if shape is not None and (arr.ndim != len(shape)
                              or any(s is not None and s != n for s, n in zip(shape, arr.shape))):
        raise InputError(f'{name} must have shape {shape} (None: any), got {arr.shape}')
    return int(arr.ctypes.data)


_WRITTEN = {'x', 's', 'hist', 's_bak', 'hist_bak', 'cstate', 'chist', 'dstate', 'dhist', 'rec', 'metrics', 'out',
            'status', 'sstate', 'g', 'es', 'eb', 'sent', 'm', 'ss'}
_POOL: ThreadPoolExecutor | None = None
_LOCAL = threading.local()


@contextmanager
def serial() -> Iterator[None]:
    """Run this thread's batches one run after another (a study's task: its scheduler uses the cores)."""
    before = getattr(_LOCAL, 'serial', False)
    _LOCAL.serial = True
    try:
        yield
    finally:
        _LOCAL.serial = before


def _pool() -> ThreadPoolExecutor:
    global _POOL
    if _POOL is None:
        _POOL = ThreadPoolExecutor(max_workers=os.cpu_count() or 1, thread_name_prefix='dc-kernel')
    return _POOL


def _run_all(c_run: Callable[..., None], nb: int, args: tuple[Any, ...]) -> None:
    """``c_run(b, *args)`` for every run ``b`` on the pool.

    On an exception here (Ctrl-C), the runs already going still write into the caller's arrays
    through raw pointers: they are waited for before the arrays can be freed (else: a segfault).
    """
    futures = [_pool().submit(c_run, b, *args) for b in range(nb)]
    try:
        for f in futures:
            f.result()
    except BaseException:
        for f in futures:
            f.cancel()
        wait(futures)
        raise


def wrappers(lib: ctypes.CDLL) -> dict[str, Callable[..., Any]]:
    """Return the wrapped kernels by the name of the Python function each replaces."""
    lay = layout(lib)
    ng, ns, nm, nn, nns = lay['NG'], lay['NS'], lay['NM'], lay['NN'], lay['NNS']
    ne, nes, neb, e_size = lay['NE'], lay['NES'], lay['NEB'], lay['E_SIZE']
    c_rk4, c_adv, c_law = lib.dc_rk4_hold, lib.dc_advance, lib.dc_law_step
    c_run, c_replay, c_window = lib.dc_run_one, lib.dc_replay_loop, lib.dc_set_window
    c_push, c_estimate, c_est_step, c_auto = (lib.dc_estimator_push, lib.dc_estimator_estimate, lib.dc_estimator_step,
                                              lib.dc_run_auto)

    def est_ptrs(ep: np.ndarray, es: np.ndarray, eb: np.ndarray) -> tuple[int, int, int]:
        # the buffers must hold what the settings say: 2 * size samples a row
        pe, ps, pb = _ptr(ep, 'ep', shape=(ne,)), _ptr(es, 'es', shape=(nes,)), _ptr(eb, 'eb', shape=(neb, None))
        size = ep[e_size]
        if not (size >= 1 and eb.shape[1] == 2 * int(size) and ep[lay['E_WINDOW']] + ep[lay['E_SMAX']] + 2 <= size):
            raise InputError(f'estimator buffers of {eb.shape[1]} samples a row do not fit settings of size {size}')
        return pe, ps, pb

    def estimator_push(ep: np.ndarray, es: np.ndarray, eb: np.ndarray, u1: float, u2: float, y1: float, y2: float,
                       valid: bool) -> bool:
        return bool(c_push(*est_ptrs(ep, es, eb), u1, u2, y1, y2, bool(valid)))

    def estimator_estimate(ep: np.ndarray, es: np.ndarray, eb: np.ndarray) -> bool:
        return bool(c_estimate(*est_ptrs(ep, es, eb)))

    def estimator_step(ep: np.ndarray, es: np.ndarray, eb: np.ndarray, u1: float, u2: float, y1: float, y2: float,
                       valid: bool, tau_ns: int, elapsed: float) -> int:
        return int(c_est_step(*est_ptrs(ep, es, eb), u1, u2, y1, y2, bool(valid), tau_ns, elapsed))

    def bind_push(ep: np.ndarray, es: np.ndarray, eb: np.ndarray) -> Callable[..., bool]:
        # estimator_push on fixed arrays, checked once: a node enters a sample 1000 times a second
        pe, ps, pb = est_ptrs(ep, es, eb)

        def push(u1: float, u2: float, y1: float, y2: float, valid: bool) -> bool:
            return bool(c_push(pe, ps, pb, u1, u2, y1, y2, valid))

        push.arrays = (ep, es, eb)  # type: ignore[attr-defined] # the pointers stay valid while they live
        return push

    def bind_step(ep: np.ndarray, es: np.ndarray, eb: np.ndarray) -> Callable[..., int]:
        pe, ps, pb = est_ptrs(ep, es, eb)

        def step(u1: float, u2: float, y1: float, y2: float, valid: bool, tau_ns: int, elapsed: float) -> int:
            return c_est_step(pe, ps, pb, u1, u2, y1, y2, valid, tau_ns, elapsed)  # type: ignore[no-any-return]

        step.arrays = (ep, es, eb)  # type: ignore[attr-defined] # as above
        return step

    estimator_push.bind = bind_push  # type: ignore[attr-defined]
    estimator_step.bind = bind_step  # type: ignore[attr-defined]

    def run_auto(  # type: ignore[no-untyped-def]
        ref: np.ndarray, p: np.ndarray, dist: np.ndarray, plim: np.ndarray, x: np.ndarray, g: np.ndarray,
        s: np.ndarray, chist: np.ndarray, dstate: np.ndarray, dhist: np.ndarray, d: int, f: float, due: np.ndarray,
        sent: np.ndarray, h: float, substeps: int, rec: np.ndarray, m: np.ndarray, sp: np.ndarray, ss: np.ndarray,
        noise: np.ndarray, ep: np.ndarray, es: np.ndarray, eb: np.ndarray, tau_ns: int, estimating: bool,
        snap: float,
    ) -> int:
        n = ref.shape[0]
        if not 0 <= int(d) <= dhist.shape[0] - 2:
            raise InputError(f'a delay of {d} samples beyond a delay line of {dhist.shape[0]}')
        if due.shape[0] not in (0, n) or (due.shape[0] and sent.shape[0] < n):
            raise InputError(f'a schedule of {due.shape[0]} (and {sent.shape[0]} sent) for {n} steps')
        if sp[lay['N_NOISE']] > 0.0 and noise.shape[0] < n:
            raise InputError(f'noise of {noise.shape[0]} rows is too short for {n} steps')
        if estimating:
            # every window tau_hat may take (from its start to max_delay) must fit the history: max_assumed_delay
            top = max(float(ep[lay['E_MAX_DELAY']]), int(tau_ns) * 1e-9) / h
            wmax = math.floor(top) + (1 if top - math.floor(top) > 1.0 - snap else 0)
            if wmax + 2 > chist.shape[0]:
                raise InputError(f'tau_hat up to {top * h} s beyond a history of {chist.shape[0]} samples')
        pe, pes, peb = est_ptrs(ep, es, eb) if estimating else (_ptr(ep, 'ep'), _ptr(es, 'es'), _ptr(eb, 'eb'))
        return int(c_auto(
            n, _ptr(ref, 'ref', shape=(None, 4)), _ptr(p, 'p', shape=(7,)), _ptr(dist, 'dist', shape=(6,)),
            _ptr(plim, 'plim', shape=(2,)), _ptr(x, 'x', shape=(4,)), _ptr(g, 'g', shape=(ng,)),
            _ptr(s, 's', shape=(ns,)), _ptr(chist, 'chist', shape=(None, 2)), chist.shape[0],
            _ptr(dstate, 'dstate', shape=(1,)), _ptr(dhist, 'dhist', shape=(None, 2)), dhist.shape[0], int(d),
            float(f), _ptr(due, 'due', np.int64, (None,)), due.shape[0], _ptr(sent, 'sent', shape=(None, 2)), h,
            _count(substeps), _ptr(rec, 'rec', shape=(n, 11)), _ptr(m, 'm', shape=(nm,)),
            _ptr(sp, 'sp', shape=(nn,)), _ptr(ss, 'ss', shape=(nns,)), _ptr(noise, 'noise', shape=(None, 2)),
            pe, pes, peb, int(tau_ns), int(bool(estimating)), float(snap),
        ))  # fmt: skip

    def set_window(g: np.ndarray, s: np.ndarray, hist: np.ndarray, d: int, f: float) -> None:
        if not 0 <= int(d) <= hist.shape[0] - 2:
            raise InputError(f'window of {d} samples beyond a history of {hist.shape[0]}')
        c_window(_ptr(g, 'g', shape=(ng,)), _ptr(s, 's', shape=(ns,)), _ptr(hist, 'hist', shape=(None, 2)),
                 hist.shape[0], int(d), float(f))  # fmt: skip

    def bind_set_window(g: np.ndarray, s: np.ndarray, hist: np.ndarray) -> Callable[[int, float], None]:
        # set_window on fixed arrays, checked once: a node moves its window up to 1000 times a second
        pg, ps, ph = _ptr(g, 'g', shape=(ng,)), _ptr(s, 's', shape=(ns,)), _ptr(hist, 'hist', shape=(None, 2))
        n = hist.shape[0]

        def move(d: int, f: float) -> None:
            if not 0 <= d <= n - 2:
                raise InputError(f'window of {d} samples beyond a history of {n}')
            c_window(pg, ps, ph, n, d, f)

        move.arrays = (g, s, hist)  # type: ignore[attr-defined] # the pointers stay valid while they live
        return move

    set_window.bind = bind_set_window  # type: ignore[attr-defined]

    def rk4_hold(  # type: ignore[no-untyped-def]
        p: np.ndarray, dist: np.ndarray, x: np.ndarray, t: float, duration: float, u1: float, u2: float, substeps: int,
    ) -> None:
        c_rk4(_ptr(p, 'p', shape=(7,)), _ptr(dist, 'dist', shape=(6,)), _ptr(x, 'x', shape=(4,)),
              t, duration, u1, u2, _count(substeps))  # fmt: skip

    def bind_rk4_hold(p: np.ndarray, dist: np.ndarray, x: np.ndarray, substeps: int) -> Callable[..., None]:
        # rk4_hold on fixed arrays, checked once: a plant steps its arm 1000 times a second (3 checks: 18 us)
        pp, pd, px = _ptr(p, 'p', shape=(7,)), _ptr(dist, 'dist', shape=(6,)), _ptr(x, 'x', shape=(4,))
        n = _count(substeps)

        def step(t: float, duration: float, u1: float, u2: float) -> None:
            c_rk4(pp, pd, px, t, duration, u1, u2, n)

        step.arrays = (p, dist, x)  # type: ignore[attr-defined] # the pointers stay valid while they live
        return step

    rk4_hold.bind = bind_rk4_hold  # type: ignore[attr-defined]

    def advance(  # type: ignore[no-untyped-def]
        p: np.ndarray, dist: np.ndarray, x: np.ndarray, t: float, h: float, frac: float, u_early1: float,
        u_early2: float, u_late1: float, u_late2: float, substeps: int,
    ) -> None:
        c_adv(_ptr(p, 'p', shape=(7,)), _ptr(dist, 'dist', shape=(6,)), _ptr(x, 'x', shape=(4,)),
              t, h, frac, u_early1, u_early2, u_late1, u_late2, _count(substeps))  # fmt: skip

    def law_step(  # type: ignore[no-untyped-def]
        g: np.ndarray, s: np.ndarray, hist: np.ndarray, h: float, t: float, q1: float, q2: float, dq1: float,
        dq2: float, qd1: float, qd2: float, dqd1: float, dqd2: float,
    ) -> tuple[float, float]:
        r = c_law(_ptr(g, 'g', shape=(ng,)), _ptr(s, 's', shape=(ns,)), _ptr(hist, 'hist', shape=(None, 2)),
                  hist.shape[0], h, t, q1, q2, dq1, dq2, qd1, qd2, dqd1, dqd2)  # fmt: skip
        return r.a, r.b

    def bind_law_step(g: np.ndarray, s: np.ndarray, hist: np.ndarray) -> Callable[..., tuple[float, float]]:
        # law_step on fixed arrays, checked once: a node steps one controller 1000 times a second
        pg, ps, ph = _ptr(g, 'g', shape=(ng,)), _ptr(s, 's', shape=(ns,)), _ptr(hist, 'hist', shape=(None, 2))
        n = hist.shape[0]

        def step(  # type: ignore[no-untyped-def]
            h: float, t: float, q1: float, q2: float, dq1: float, dq2: float, qd1: float, qd2: float, dqd1: float,
            dqd2: float,
        ) -> tuple[float, float]:
            r = c_law(pg, ps, ph, n, h, t, q1, q2, dq1, dq2, qd1, qd2, dqd1, dqd2)
            return r.a, r.b

        step.arrays = (g, s, hist)  # type: ignore[attr-defined] # the pointers stay valid while they live
        return step

    law_step.bind = bind_law_step  # type: ignore[attr-defined]

    def loop(  # type: ignore[no-untyped-def]
        ref: np.ndarray, p: np.ndarray, dist: np.ndarray, plim: np.ndarray, x: np.ndarray, gains: np.ndarray,
        cstate: np.ndarray, chist: np.ndarray, dstate: np.ndarray, dhist: np.ndarray, dd: np.ndarray, df: np.ndarray,
        h: float, substeps: int, rec_every: int, rec: np.ndarray, metrics: np.ndarray, sense: np.ndarray,
        sstate: np.ndarray, noise: np.ndarray,
    ) -> None:
        nb = x.shape[0]
        nrec = rec.shape[1]
        if rec_every > 0 and (ref.shape[0] - 1) // rec_every >= nrec:
            raise InputError(f'record buffer of {nrec} rows is too short for {ref.shape[0]} steps')
        if np.any(sense[:, lay['N_NOISE']] > 0.0) and noise.shape[1] < ref.shape[0]:
            raise InputError(f'noise of {noise.shape[1]} rows is too short for {ref.shape[0]} steps')
        args = (
            ref.shape[0], _ptr(ref, 'ref', shape=(None, 4)), _ptr(p, 'p', shape=(nb, 7)),
            _ptr(dist, 'dist', shape=(nb, 6)), _ptr(plim, 'plim', shape=(nb, 2)), _ptr(x, 'x', shape=(nb, 4)),
            _ptr(gains, 'gains', shape=(nb, ng)), _ptr(cstate, 'cstate', shape=(nb, ns)),
            _ptr(chist, 'chist', shape=(nb, None, 2)), chist.shape[1], _ptr(dstate, 'dstate', shape=(nb, 1)),
            _ptr(dhist, 'dhist', shape=(nb, None, 2)), dhist.shape[1], _ptr(dd, 'dd', np.int64, (nb,)),
            _ptr(df, 'df', shape=(nb,)), h, _count(substeps), int(rec_every), _ptr(rec, 'rec', shape=(nb, None, 8)),
            nrec, _ptr(metrics, 'metrics', shape=(nb, nm)), _ptr(sense, 'sense', shape=(nb, nn)),
            _ptr(sstate, 'sstate', shape=(nb, nns)), _ptr(noise, 'noise', shape=(nb, None, 2)), noise.shape[1],
        )  # fmt: skip
        # Runs are independent: one task each, spread over the cores (ctypes drops the GIL), unless this
        # thread is one of a scheduler's that spreads the work itself (serial()).
        if nb == 1 or (os.cpu_count() or 1) == 1 or getattr(_LOCAL, 'serial', False):
            for b in range(nb):
                c_run(b, *args)
        else:
            _run_all(c_run, nb, args)

    def replay_loop(  # type: ignore[no-untyped-def]
        g: np.ndarray, s: np.ndarray, hist: np.ndarray, s_bak: np.ndarray, hist_bak: np.ndarray, h: float,
        stamps: np.ndarray, q: np.ndarray, dq: np.ndarray, qr: np.ndarray, dqr: np.ndarray, plan: np.ndarray,
        held: np.ndarray, dhat: np.ndarray, fhat: np.ndarray, out: np.ndarray, status: np.ndarray,
    ) -> int:
        n = stamps.shape[0]
        if np.any(dhat > hist.shape[0] - 2):
            raise InputError(f'a window of {int(dhat.max())} samples beyond a history of {hist.shape[0]}')
        return int(c_replay(
            _ptr(g, 'g', shape=(ng,)), _ptr(s, 's', shape=(ns,)), _ptr(hist, 'hist', shape=(None, 2)),
            _ptr(s_bak, 's_bak', shape=(ns,)), _ptr(hist_bak, 'hist_bak', shape=hist.shape), hist.shape[0],
            h, n, _ptr(stamps, 'stamps', np.int64, (n,)), _ptr(q, 'q', shape=(n, 2)),
            _ptr(dq, 'dq', shape=(n, 2)), _ptr(qr, 'qr', shape=(n, 2)), _ptr(dqr, 'dqr', shape=(n, 2)),
            _ptr(plan, 'plan', np.int8, (n,)), _ptr(held, 'held', np.int64, (n,)),
            _ptr(dhat, 'dhat', np.int64, (n,)), _ptr(fhat, 'fhat', shape=(n,)),
            _ptr(out, 'out', shape=(n, 2)), _ptr(status, 'status', np.int8, (n,)),
        ))  # fmt: skip

    return {'rk4_hold': rk4_hold, 'advance': advance, 'law_step': law_step, '_loop': loop, 'replay_loop': replay_loop,
            'set_window': set_window, 'estimator_push': estimator_push, 'estimator_estimate': estimator_estimate,
            'estimator_step': estimator_step, '_run_auto': run_auto}


def _count(n: Any) -> int:
    # a substep count below 1 would divide by zero in C where Python raises
    n = int(n)
    if n < 1:
        raise InputError(f'substeps must be at least 1, got {n}')
    return n
