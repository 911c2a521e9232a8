"""One place that decides how the numeric kernels are compiled.

The plant and controller kernels are plain functions over float64 arrays written in
the subset of Python that numba compiles. Set NUMBA_DISABLE_JIT=1 to run the very
same code interpreted (slow, but steppable in a debugger).
"""
from __future__ import annotations

from numba import njit as _njit


def kernel(fn):
    """Compile `fn` ahead of first use and cache the machine code next to the source."""
    return _njit(cache=True, fastmath=False, nogil=True)(fn)
