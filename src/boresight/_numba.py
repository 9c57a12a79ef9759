"""The numba options, written once: every compiled function of boresight is made by one of these.

``cache=True`` keeps the machine code between runs (the first run compiles: docs/performance.md);
``error_model="numpy"`` makes a division by zero give inf/NaN, as numpy does, instead of raising —
the kernels turn such rays into statuses.

**numba is loaded on first use, not on import.**  Importing numba and building its registries costs ≈ 0.5 s,
more than a small job's whole work, so the decorators here make no dispatcher at import: they record the function,
and the first call of any kernel (or :func:`load`) imports numba, with the process's CPU target chosen
(:func:`boresight._kernel_cache.import_numba`), makes every recorded dispatcher, and puts them in place of the
placeholders in the modules' globals — where numba looks a kernel's callees up when it compiles it, so a kernel
calling another sees a dispatcher.  A kernel module writes ``from boresight._numba import nb`` for ``nb.prange``
(the placeholder, swapped for numba itself the same way).  A job under :data:`SMALL_JOB_ROWS` rows in a process that
has not loaded numba runs the numpy reference instead (:func:`for_job`): a one-row ``boresight locate`` never loads
numba (tests/test_numba_lazy.py).
"""

from __future__ import annotations

import functools
import os
import sys
import threading

from boresight._compile_ahead import SMALL_JOB_ENV, numba_loaded, watch

__all__ = [
    "kernel",
    "nogil_kernel",
    "in_threads",
    "THREAD_PART_ROWS",
    "parallel_kernel",
    "Kernel",
    "PARALLEL_MIN_ROWS",
    "SMALL_JOB_ROWS",
    "inline",
    "OPTIONS",
    "ENGINES",
    "select",
    "for_job",
    "load",
    "loaded",
    "nb",
    "CHAIN_MIN_ROWS",
    "MATMUL_MIN_ROWS",
    "read_only",
]

#: the options every compiled function shares
OPTIONS = {"cache": True, "error_model": "numpy"}


class _NumbaPlaceholder:
    """``nb`` before numba is loaded: an attribute of it loads numba (a kernel's body reads ``nb.prange`` only
    when numba compiles it, by which time the modules hold numba itself)."""

    def __getattr__(self, name):
        return getattr(load(), name)

    def __repr__(self):
        return "<numba, not loaded yet (boresight._numba)>"


_PLACEHOLDER = _NumbaPlaceholder()
#: numba once loaded (:func:`load`), the placeholder before
nb = _PLACEHOLDER
_module = None  # numba, once loaded
_pending: list = []  # the functions decorated before numba was loaded, in order
_lock = threading.RLock()


def loaded() -> bool:
    """Whether this process has loaded numba and made boresight's dispatchers."""
    return _module is not None


def load():
    """numba, loaded: on the first call, every kernel decorated so far made a dispatcher and put in place of its
    placeholder in the globals of boresight's modules (where numba looks callees up at compile time)."""
    global _module, nb
    if _module is not None:
        return _module
    with _lock:
        if _module is not None:
            return _module
        from boresight._kernel_cache import import_numba

        numba = (
            import_numba()
        )  # with the process's CPU target chosen (the wheel's kernels on a first run)
        pending = list(_pending)
        for item in pending:
            item._build(numba)
        swap = {id(x): x._disp for x in pending if isinstance(x, _Lazy)}
        swap[id(_PLACEHOLDER)] = numba
        spaces = [vars(m) for name, m in list(sys.modules.items()) if _ours(name, m)]
        spaces += [
            x._twin_globals
            for x in pending
            if isinstance(x, Kernel) and x._twin_globals is not None
        ]
        for space in spaces:
            for key, value in list(space.items()):
                new = swap.get(id(value))
                if new is not None:
                    space[key] = new
        _pending.clear()
        nb = numba
        _module = numba
    numba_loaded()  # a first run's helper, now that the command is known to compile
    return numba


def _ours(name: str, module) -> bool:
    return module is not None and (name == "boresight" or name.startswith("boresight."))


class _Lazy:
    """A compiled function before numba is loaded: calling it (or asking anything of it but ``signatures``)
    loads numba; the modules then hold its dispatcher instead (:func:`load`)."""

    def __init__(self, fn, options: dict):
        self.py_func = fn
        self._options = options
        self._disp = None
        functools.update_wrapper(self, fn)

    def _build(self, numba) -> None:
        self._disp = _watched(numba.njit(**self._options)(self.py_func), self.py_func)

    def __call__(self, *args, **kwargs):
        if self._disp is None:
            load()
        return self._disp(*args, **kwargs)

    @property
    def boresight_dispatcher(self):
        """The dispatcher (numba loaded)."""
        if self._disp is None:
            load()
        return self._disp

    def __getattr__(self, name):
        if name.startswith("__"):
            raise AttributeError(name)
        if self._disp is None:
            if name == "signatures":
                return []  # nothing compiled in this process yet
            load()
        return getattr(self._disp, name)


def _compiled(fn, options: dict):
    with _lock:
        if _module is not None:
            return _watched(_module.njit(**options)(fn), fn)
        lazy = _Lazy(fn, options)
        _pending.append(lazy)
        return lazy


def kernel(fn):
    """A compiled function (called from Python or from other kernels)."""
    return _compiled(fn, OPTIONS)


def nogil_kernel(fn):
    """A compiled function that releases the GIL while it runs, for :func:`in_threads` to call on parts of a job."""
    return _compiled(fn, {**OPTIONS, "nogil": True})


#: the threads of :func:`in_threads`, by count (a forked child starts without its parent's: their threads are not in it)
_pool: dict = {}
if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_pool.clear)


#: rows of one part of :func:`in_threads` at least (a part costs a task's hand-over, ≈ 10–20 µs)
THREAD_PART_ROWS = 8192


def in_threads(n: int, call) -> None:
    """``call(lo, hi)`` over rows 0…*n*: for a job of at least :data:`PARALLEL_MIN_ROWS` rows, in contiguous parts
    (four a thread, of ≥ :data:`THREAD_PART_ROWS` rows) taken in turn by numba's number of threads — a thread that a
    busy core slows takes fewer — else in one call.  *call* runs a :func:`nogil_kernel` on its rows.

    In place of a :func:`parallel_kernel` where a ``prange`` loop would pass large tuples to its body: numba's
    parallel build of such a loop took 270–330 s to compile, against 1.5 s for the same loop serial
    (docs/performance.md, session 28).  Each row is computed by the same code either way: the same bits."""
    threads = _module.get_num_threads() if _module is not None else 1
    if n < PARALLEL_MIN_ROWS or threads < 2:
        call(0, n)
        return
    with _lock:
        pool = _pool.get(threads)
        if pool is None:
            from concurrent.futures import ThreadPoolExecutor

            pool = _pool[threads] = ThreadPoolExecutor(threads, thread_name_prefix="boresight-rows")
    k = max(min(4 * threads, n // THREAD_PART_ROWS), threads)
    cuts = [n * i // k for i in range(k + 1)]
    for part in [pool.submit(call, cuts[i], cuts[i + 1]) for i in range(k)]:
        part.result()


def _watched(disp, fn, build: str | None = None):
    """*disp*, known to :mod:`boresight._compile_ahead` (a first run's compiling on a second core)."""
    from boresight._kernel_cache import attach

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
        import inspect

        params = list(inspect.signature(fn).parameters)
        self._rows = params.index(rows) if rows else 0
        self._serial_globals = serial_globals
        self._twin_globals = None
        self._parallel = self._serial = None
        self.py_func = fn
        functools.update_wrapper(self, fn)
        with _lock:
            if _module is not None:
                self._build(_module)
            else:
                _pending.append(self)

    def _build(self, numba) -> None:
        import types

        fn = self.py_func
        if self._serial_globals is not None:  # made now, with the module's every global defined
            self._twin_globals = {**fn.__globals__, **self._serial_globals}
        glob = fn.__globals__ if self._twin_globals is None else self._twin_globals
        twin = types.FunctionType(fn.__code__, glob, fn.__name__, fn.__defaults__, fn.__closure__)
        twin.__qualname__ = fn.__qualname__ + "_serial"  # its own cache file
        twin.__module__ = fn.__module__
        self._parallel = _watched(numba.njit(parallel=True, **OPTIONS)(fn), fn, "parallel")
        self._serial = _watched(numba.njit(**OPTIONS)(twin), fn, "serial")

    @property
    def parallel(self):
        """The threaded build (numba loaded)."""
        if self._parallel is None:
            load()
        return self._parallel

    @property
    def serial(self):
        """The serial build (numba loaded)."""
        if self._serial is None:
            load()
        return self._serial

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
    return _compiled(fn, {"inline": "always", **OPTIONS})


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


#: a job of fewer rows than this, in a process that has not loaded numba yet, runs the numpy reference
#: (:func:`for_job`): loading numba and its kernels (≈ 0.5 s, docs/performance.md) costs more than such a job's
#: whole work in numpy (≈ 0.5 ms for one row with refraction, ≈ 20 ms for 4096).  ``$BORESIGHT_SMALL_JOB_ROWS``
#: sets another (0: every job runs the engine it is given)
SMALL_JOB_ROWS = 4096
_SMALL_ENV = SMALL_JOB_ENV


@functools.cache
def _small_job_rows() -> int:
    import os

    text = os.environ.get(_SMALL_ENV)
    if text is None:
        return SMALL_JOB_ROWS
    try:
        rows = int(text)
    except ValueError:
        rows = -1
    if rows < 0:
        from boresight.errors import InputError

        raise InputError(
            f"${_SMALL_ENV}={text!r}: expected a whole number of rows ≥ 0 (0: no numpy for small jobs)"
        )
    return rows


def for_job(engine: str, n: int) -> str:
    """The engine a job of *n* rows runs: ``numba`` becomes ``numpy`` for a small job (fewer than
    :data:`SMALL_JOB_ROWS` rows) while this process has not loaded numba, and stays ``numba`` once it has.  The two
    engines agree to 2 µm (more only where floating point moves a grazing ray's point:
    tests/test_kernels.py::test_locate_kernel_matches_numpy_reference), so the choice moves no figure; *engine* is
    checked.

    >>> for_job("numpy", 10**6), for_job("numba", 10**6)
    ('numpy', 'numba')
    """
    engine = select(engine)
    if engine == "numba" and n < _small_job_rows() and not loaded():
        return "numpy"
    return engine
