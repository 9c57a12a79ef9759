"""The numba options, written once: every compiled function of boresight is made by one of these.

``cache=True`` keeps the machine code between runs (the first run compiles: docs/performance.md);
``error_model="numpy"`` makes a division by zero give inf/NaN, as numpy does, instead of raising —
the kernels turn such rays into statuses.
"""

from __future__ import annotations

import numba as nb

__all__ = [
    "kernel",
    "parallel_kernel",
    "inline",
    "OPTIONS",
    "ENGINES",
    "select",
    "CHAIN_MIN_ROWS",
    "MATMUL_MIN_ROWS",
]

#: the options every compiled function shares
OPTIONS = {"cache": True, "error_model": "numpy"}


def kernel(fn):
    """A compiled function (called from Python or from other kernels)."""
    return nb.njit(**OPTIONS)(fn)


def parallel_kernel(fn):
    """A compiled function whose ``numba.prange`` loops run on all cores."""
    return nb.njit(parallel=True, **OPTIONS)(fn)


def inline(fn):
    """A compiled helper inlined into the kernels that call it (one-line formulas)."""
    return nb.njit(inline="always", **OPTIONS)(fn)


#: the two ways every batch routine can run: the compiled kernel, or the pure-numpy reference it is tested
#: against
ENGINES = ("numba", "numpy")
#: below these many rows the compiled loop costs more (call and dispatch) than it saves, so even with
#: ``engine="numba"`` numpy runs: the per-row chain (a stack of poses) and the stacked 3 × 3 matmul
CHAIN_MIN_ROWS = 4096
MATMUL_MIN_ROWS = 2048


def select(engine: str, n: int | None = None, min_rows: int = 0) -> str:
    """The engine a call on *n* rows runs: *engine* checked against :data:`ENGINES`; ``numba`` falls back to
    ``numpy`` below *min_rows*.  The one place an engine is chosen.

    >>> select("numba", 10, min_rows=4096), select("numba"), select("numpy", 10**6)
    ('numpy', 'numba', 'numpy')
    """
    if engine not in ENGINES:
        from boresight.errors import InputError

        raise InputError(f"engine={engine!r}: expected one of {', '.join(ENGINES)}")
    if engine == "numba" and n is not None and n < min_rows:
        return "numpy"
    return engine
