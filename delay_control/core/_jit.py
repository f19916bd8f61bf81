"""Optional numba compilation of the hot loops.

Every kernel in the core is plain Python over floats and numpy arrays, written
in the subset numba compiles.  With numba installed they are compiled (and
cached on disk); without it, or with ``NUMBA_DISABLE_JIT=1``, the very same
functions run as Python.  Both give the same numbers; only the speed differs.
"""

from __future__ import annotations

from typing import Any, Callable, TypeVar

F = TypeVar('F', bound=Callable[..., Any])

try:  # pragma: no cover - exercised by whichever environment runs the tests
    import numba as _numba

    HAVE_NUMBA = not _numba.config.DISABLE_JIT
except ImportError:  # pragma: no cover
    _numba = None
    HAVE_NUMBA = False


def jit(func: F) -> F:
    """Compile ``func`` with numba (nopython, cached) when available."""
    if _numba is None:
        return func
    return _numba.njit(cache=True, nogil=True)(func)  # type: ignore[no-any-return]


def jit_parallel(func: F) -> F:
    """Like :func:`jit`, with ``prange`` loops spread over the cores."""
    if _numba is None:
        return func
    return _numba.njit(cache=True, nogil=True, parallel=True)(func)  # type: ignore[no-any-return]


if _numba is not None:
    prange = _numba.prange
else:  # pragma: no cover
    prange = range
