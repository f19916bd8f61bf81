"""Which implementation of the hot loops runs: compiled C, numba, or plain Python.

Every kernel in the core is plain Python in the subset numba compiles; the Python function
is the reference.  ``native``: the same loops transcribed to C (``_kernels.c``), built by
``setup.py`` and loaded with ctypes, so a fresh process starts fast (:mod:`._native`);
``numba``: the Python source compiled by numba (the ``fast`` extra), cached on disk;
``python``: the source as it is.  The default is the first available in that order;
``DELAY_CONTROL_KERNELS=native|numba|python`` chooses one (and fails loudly when it is not
available); ``NUMBA_DISABLE_JIT=1`` still turns numba off.  All three agree to rounding (tested).
"""

from __future__ import annotations

import contextlib
import os
from typing import Any, Callable, TypeVar

from delay_control.core.errors import ConfigError

F = TypeVar('F', bound=Callable[..., Any])

ENV = 'DELAY_CONTROL_KERNELS'
BACKENDS = ('native', 'numba', 'python')


def _numba() -> Any:
    try:
        import numba  # noqa: PLC0415 -- imported only when chosen: it costs 0.2-0.3 s
    except ImportError:
        return None
    return None if numba.config.DISABLE_JIT else numba


def _select() -> tuple[str, Any, Any]:
    from delay_control.core import _native  # noqa: PLC0415 -- it loads numpy, only when a kernel is chosen

    want = os.environ.get(ENV, '').strip().lower()
    if want and want not in BACKENDS:
        raise ConfigError(f'{ENV}={want!r}: choose one of {", ".join(BACKENDS)}')
    if want in ('', 'native'):
        lib = _native.load()
        if lib is not None:
            return 'native', lib, None
        if want:
            raise ConfigError(f'{ENV}=native, but the compiled kernels are not built (no C compiler at install?)')
    if want in ('', 'numba'):
        nb = _numba()
        if nb is not None:
            return 'numba', None, nb
        if want:
            raise ConfigError(f'{ENV}=numba, but numba is not installed (pip install .[fast]) '
                              'or NUMBA_DISABLE_JIT is set')
    return 'python', None, None


BACKEND, _LIB, _NUMBA = _select()
_WRAPPED: dict[str, Callable[..., Any]] | None = None


def jit(func: F) -> F:
    """Compile ``func`` with numba (nopython, cached) under the numba backend; else return it."""
    if _NUMBA is None:
        return func
    return _NUMBA.njit(cache=True, nogil=True)(func)  # type: ignore[no-any-return]


def jit_parallel(func: F) -> F:
    """Like :func:`jit`, with ``prange`` loops spread over the cores."""
    if _NUMBA is None:
        return func
    return _NUMBA.njit(cache=True, nogil=True, parallel=True)(func)  # type: ignore[no-any-return]


def kernel(func: F, *, parallel: bool = False, numba: bool = True) -> F:
    """An entry point of the hot loops: its C version under the native backend, else :func:`jit`.

    The C function replacing ``func`` has its exact signature; the Python original
    stays reachable as ``__wrapped__`` (the reference the tests compare with).  ``numba=False``: a
    kernel whose reference is numpy outside numba's subset (the delay estimator): C under the
    native backend, else the Python function as it is.
    """
    global _WRAPPED
    if _LIB is None:
        if not numba:
            return func
        return jit_parallel(func) if parallel else jit(func)
    from delay_control.core import _native  # noqa: PLC0415 -- as in _select

    if _WRAPPED is None:
        _WRAPPED = _native.wrappers(_LIB)
    _native.check_layout(_LIB, func.__globals__, func.__module__)
    wrapped = _WRAPPED[func.__name__]
    wrapped.__wrapped__ = func  # type: ignore[attr-defined]
    wrapped.__doc__ = func.__doc__
    wrapped.__qualname__ = func.__qualname__
    wrapped.__module__ = func.__module__
    return wrapped  # type: ignore[no-any-return]


if _NUMBA is not None:
    prange = _NUMBA.prange
else:  # pragma: no cover
    prange = range


def serial() -> Any:
    """A context in which this thread's batched loops run their runs one after another, not over the cores.

    For a scheduler that runs several batches at once on its own threads (a study's tasks); the
    numbers are the same either way.  Only the native kernels spread runs themselves; else a no-op.
    """
    from delay_control.core import _native  # noqa: PLC0415 -- as in _select

    return _native.serial() if _LIB is not None else contextlib.nullcontext()
