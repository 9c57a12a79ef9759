"""The numba options, written once: every compiled function of boresight is made by one of these.

``cache=True`` keeps the machine code between runs (the first run compiles: docs/performance.md);
``error_model="numpy"`` makes a division by zero give inf/NaN, as numpy does, instead of raising —
the kernels turn such rays into statuses.
"""

from __future__ import annotations

from boresight._compile_ahead import watch
from boresight._kernel_cache import attach, import_numba

nb = (
    import_numba()
)  # with the process's CPU target chosen: the wheel's kernels on a first run (_kernel_cache)

__all__ = [
    "kernel",
    "parallel_kernel",
    "Kernel",
    "PARALLEL_MIN_ROWS",
    "inline",
    "OPTIONS",
    "ENGINES",
    "select",
    "CHAIN_MIN_ROWS",
    "MATMUL_MIN_ROWS",
    "read_only",
]

#: the options every compiled function shares
OPTIONS = {"cache": True, "error_model": "numpy"}


def kernel(fn):
    """A compiled function (called from Python or from other kernels)."""
    return _watched(nb.njit(**OPTIONS)(fn), fn)


def _watched(disp, fn, build: str | None = None):
    """*disp*, known to :mod:`boresight._compile_ahead` (a first run's compiling on a second core)."""
    attach(disp)
    watch(disp, fn.__module__, fn.__name__, build)
    return disp


#: below this many rows a :func:`parallel_kernel` runs its serial build: no thread start-up per call, and a job that
#: never reaches it never compiles the threaded build, which takes 3–4× as long to compile (first hit: 17.6 s
#: against 5.1 s; docs/performance.md).  At this size the costliest kernel per row (the first hit, ≈ 0.65 µs a ray)
#: takes ≈ 20 ms on one core, so the threads would save ≈ 10 ms where they cost seconds to compile
PARALLEL_MIN_ROWS = 32768


class Kernel:
    """A compiled function with two builds of the same code: ``parallel`` (its ``numba.prange`` loops on all
    cores) and ``serial`` (``prange`` as ``range``).  A call runs ``parallel`` when the argument named *rows*
    (default: the first) has at least :data:`PARALLEL_MIN_ROWS` rows, else ``serial``.  The builds give the same
    bits: no kernel reduces across rows, and neither build reassociates floating point
    (tests/test_kernels.py::test_serial_and_parallel_builds_agree_bit_for_bit).  Each build compiles on its first
    call and is cached apart (the serial one under the name ``<function>_serial``).  *serial_globals* gives the
    serial build other values of module constants (a branch only the threaded build takes: numba prunes it)."""

    def __init__(self, fn, rows: str | None = None, serial_globals: dict | None = None):
        import functools
        import inspect
        import types

        params = list(inspect.signature(fn).parameters)
        self._rows = params.index(rows) if rows else 0
        glob = fn.__globals__ if serial_globals is None else {**fn.__globals__, **serial_globals}
        twin = types.FunctionType(fn.__code__, glob, fn.__name__, fn.__defaults__, fn.__closure__)
        twin.__qualname__ = fn.__qualname__ + "_serial"  # its own cache file
        twin.__module__ = fn.__module__
        self.parallel = _watched(nb.njit(parallel=True, **OPTIONS)(fn), fn, "parallel")
        self.serial = _watched(nb.njit(**OPTIONS)(twin), fn, "serial")
        self.py_func = fn
        functools.update_wrapper(self, fn)

    def __call__(self, *args):
        n = args[self._rows].shape[0]
        return (self.parallel if n >= PARALLEL_MIN_ROWS else self.serial)(*args)


def parallel_kernel(fn=None, *, rows: str | None = None, serial_globals: dict | None = None):
    """A compiled function whose ``numba.prange`` loops run on all cores for large jobs (:class:`Kernel`);
    *rows*: the argument whose length is the job's (default: the first); *serial_globals*: module constants the
    serial build sees otherwise (numba prunes the branches they turn off)."""
    if fn is None:
        return lambda f: Kernel(f, rows, serial_globals)
    return Kernel(fn, rows, serial_globals)


def inline(fn):
    """A compiled helper inlined into the kernels that call it (one-line formulas)."""
    return _watched(nb.njit(inline="always", **OPTIONS)(fn), fn)


#: the two ways every batch routine can run: the compiled kernel, or the pure-numpy reference it is tested
#: against
ENGINES = ("numba", "numpy")
#: below these many rows the compiled loop costs more (call and dispatch) than it saves, so even with
#: ``engine="numba"`` numpy runs: the per-row chain (a stack of poses) and the stacked 3 × 3 matmul
CHAIN_MIN_ROWS = 4096
MATMUL_MIN_ROWS = 2048


def read_only(a):
    """*a* (an ndarray) read-only, as a kernel's input: a view where it is writable (no copy).  numba compiles a
    kernel once for each mix of read-only and writable inputs it is given, and a broadcast view is read-only
    where a copy is not — so the shape of a job would pick the signature (`boresight sample`, then
    `boresight demo`, compiled pixel → ray twice)."""
    if a.flags.writeable:
        a = a.view()
        a.flags.writeable = False
    return a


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
