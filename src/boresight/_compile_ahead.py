"""A first run's compiling on a second core.

numba compiles a kernel the first time a process calls it — one kernel at a time, under a lock the whole process
shares — and keeps the machine code in its disk cache (``cache=True``), so a fresh install's first command compiles
on one core while the others wait (docs/performance.md, "a first run's compiling on two cores").  For the commands a newcomer runs first,
``data/first_run_kernels.json`` lists every kernel the command compiles — function, build, argument types — in the
order it finishes compiling them (recorded by ``python -m boresight._compile_ahead record``).  When such a command
starts and its kernels have not been compiled yet, a helper process compiles that list **from its end** — what the
command needs last, first — into the same cache, while the command compiles from the start; each process loads
from disk what the other has already written (numba looks in its cache before it compiles).

One function is compiled by one process at a time (a lock file per function): the helper skips a function the
command is compiling, and the command waits for one the helper is compiling and then loads it — so the two never
write the same cache entry at once, and no kernel is compiled twice.  Nothing here changes a result: the helper
writes the machine code numba would have written itself, from the same source and types.

The helper runs at low priority and writes nothing but the cache, its lock files (in the temporary directory) and,
once its list is done, a marker beside the cache that the command's kernels are compiled, so that later runs start
no helper; it stops when the command ends.  Off with ``BORESIGHT_COMPILE_AHEAD=0``; never on one core or without
``fcntl`` (Windows); with another numba than the list was recorded with, the helper does nothing (and later runs
start none).  A library user's process never starts one: only the command line does.

This module is imported by every command (light: no numba, no numpy) and by :mod:`boresight._numba`.
"""

from __future__ import annotations

import contextlib
import os
import sys

__all__ = ["start", "numba_loaded", "watch", "key_of", "MANIFEST"]

#: the recorded lists: {"numba": version, "python": "3.11", "commands": {key: [entry, ...]}} (a path: this
#: module is imported by every command, so it imports nothing heavier than os until a helper is wanted)
MANIFEST = os.path.join(os.path.dirname(__file__), "data", "first_run_kernels.json")
#: the sample's frames and points are small jobs, which run numpy (boresight._numba.for_job): the scenarios of the
#: commands whose job is the user's rows (_SIZED) are recorded with this set to 0, as a large job runs (the kernels
#: the helper compiles and the wheel ships); the other commands' jobs are their own, recorded as they run
SMALL_JOB_ENV = "BORESIGHT_SMALL_JOB_ROWS"
_SIZED = ("locate", "project", "footprints")
#: the options that change which kernels a command compiles (the rest only change data)
KEY_FLAGS = ("--dem", "--uncertainty", "--trajectory")
#: the commands recorded, on the data ``boresight sample`` writes into {sample} (a directory of its own)
#: commands whose first argument picks what they do (part of the key)
_BY_FIRST_ARGUMENT = ("simulate",)
_LOCATE = ("locate", "--sensor", "{sample}/sensor.toml", "--frames", "{sample}/frames.csv")
_DEM = ("--dem", "{sample}/dem.tif", "--dem-datum", "egm96")
#: run first, with a cache of their own, not recorded: the inputs of the scenarios (the README's Quick start)
PREPARE = (
    ("sample", "{sample}"),
    (
        "klv",
        "{sample}/flight.ts",
        "--at",
        "frames",
        "-o",
        "{tmp}/vf.csv",
        "--sensor-out",
        "{tmp}/vs.toml",
    ),
    (
        "frame",
        "{sample}/flight.ts",
        "--pts-s",
        "2.0",
        "-o",
        "{tmp}/still.png",
        "--frames-out",
        "{tmp}/still.csv",
    ),
    ("simulate", "paper-sec4", "-o", "{tmp}/ps4"),
    ("simulate", "multilook", "-o", "{tmp}/ml"),
)
#: the commands recorded, each with an empty kernel cache (the README's Quick start)
SCENARIOS = (
    ("sample", "{tmp}/s2"),
    ("demo", "-o", "{tmp}/demo"),
    (*_LOCATE, "--height", "1500"),
    (*_LOCATE, *_DEM),
    (*_LOCATE, *_DEM, "--uncertainty"),
    (*_LOCATE, "--trajectory", "{sample}/pos.csv", "--height", "1500"),
    (
        "project",
        "--sensor",
        "{sample}/sensor.toml",
        "--frames",
        "{sample}/frames.csv",
        "--points",
        "{sample}/points.csv",
    ),
    (
        "calibrate",
        "--sensor",
        "{sample}/sensor.toml",
        "--gcps",
        "{sample}/gcps.csv",
        "--free",
        "boresight",
        "-o",
        "{tmp}/c.toml",
    ),
    ("simulate", "paper-sec4", "-o", "{tmp}/ps4b"),
    ("simulate", "multilook", "-o", "{tmp}/mlb"),
    (
        "evaluate",
        "--sensor",
        "{tmp}/ps4/sensor_true.toml",
        "--checkpoints",
        "{tmp}/ps4/observations.csv",
    ),
    (
        "triangulate",
        "--sensor",
        "{tmp}/ml/sensor.toml",
        "--frames",
        "{tmp}/ml/looks.csv",
        "--uncertainty",
        "-o",
        "{tmp}/t.csv",
    ),
    ("footprints", "{tmp}/vf.csv", "--sensor", "{tmp}/vs.toml", "-o", "{tmp}/layers.gpkg"),
    (
        "ortho",
        "--sensor",
        "{tmp}/vs.toml",
        "--frames",
        "{tmp}/still.csv",
        "--image",
        "{tmp}/still.png",
        *_DEM,
        "-o",
        "{tmp}/o.tif",
    ),
    (
        "live",
        "{sample}/flight.ts",
        "--height-from",
        "klv_frame_center_h_msl_m",
        "--cot",
        "udp://127.0.0.1:9",
        "--log",
        "{tmp}/live.csv",
    ),
)

_ENV = "BORESIGHT_COMPILE_AHEAD"
_LOG_ENV = "BORESIGHT_COMPILE_AHEAD_LOG"
_RECORD_ENV = "BORESIGHT_COMPILE_AHEAD_RECORD"

#: this process: the helper it started (a Popen, None when none), whether it is a helper itself, and the lock
#: files' directory (set once the command's compiles are taken under the locks)
_state: dict = {"helper": None, "in_helper": False, "lock_dir": None, "command": None}
#: every dispatcher boresight made, with (module, name, build) — for :func:`_wrap_all`
_dispatchers: list = []


def key_of(command: str, args) -> str:
    """The manifest's key of a command line: the command and the options of :data:`KEY_FLAGS` it has.

    >>> key_of("locate", ["--sensor", "s.toml", "--dem", "d.tif", "--uncertainty"])
    'locate --dem --uncertainty'
    >>> key_of("simulate", ["multilook", "-o", "ml"])
    'simulate multilook'
    """
    args = list(args)
    present = {a.split("=", 1)[0] for a in args}
    first = [args[0]] if command in _BY_FIRST_ARGUMENT and args else []
    return " ".join([command, *first, *(f for f in KEY_FLAGS if f in present)])


def _enabled() -> bool:
    if os.environ.get(_ENV, "1") == "0" or (os.cpu_count() or 1) < 2:
        return False
    try:
        import fcntl  # noqa: F401
    except ImportError:
        return False
    return True


def _manifest() -> dict | None:
    import json

    try:
        with open(MANIFEST, encoding="utf-8") as f:
            return json.load(f)
    except (OSError, ValueError):
        return None


def _marker(key: str):
    """Where a finished helper says that *key*'s kernels are in the cache this process uses (a Path)."""
    import hashlib
    from pathlib import Path

    from boresight import __version__

    root = os.environ.get("NUMBA_CACHE_DIR")
    if root:
        base = Path(root)
    else:
        base = Path(__file__).with_name("__pycache__")
        if not os.access(base if base.exists() else base.parent, os.W_OK):
            base = Path.home() / ".cache" / "boresight"
    name = f"{__version__} py{sys.version_info[0]}.{sys.version_info[1]} {key}"
    return base / f"boresight-first-run-{hashlib.sha1(name.encode()).hexdigest()[:16]}.done"


def _lock_dir():
    import hashlib
    from pathlib import Path
    import tempfile

    uid = os.getuid() if hasattr(os, "getuid") else 0
    cache = os.environ.get("NUMBA_CACHE_DIR", str(Path(__file__).parent))
    d = (
        Path(tempfile.gettempdir())
        / f"boresight-compile-{uid}-{hashlib.sha1(cache.encode()).hexdigest()[:12]}"
    )
    d.mkdir(parents=True, exist_ok=True)
    return d


def start(command: str, args) -> None:
    """Remember this command line, so that the helper starts if its kernels may not be compiled yet — when the
    command loads numba (:func:`boresight._numba.load`), or at once if it has (the command line's entry point
    calls it before the command runs; cheap when there is nothing to do).  A command that never loads numba (a
    small job runs numpy: :func:`boresight._numba.for_job`) starts none.  Never raises: without a helper the
    command compiles what it needs itself, as it always did."""
    _state["command"] = (command, list(args))
    if "boresight._numba" in sys.modules and sys.modules["boresight._numba"].loaded():
        numba_loaded()


def numba_loaded() -> None:
    """Called by :func:`boresight._numba.load` once its dispatchers are made: the remembered command's helper."""
    pending, _state["command"] = _state["command"], None
    if pending is None:
        return
    try:
        _start(*pending)
    except Exception:  # noqa: BLE001 - a helper is an optimisation, never a reason for a command to fail
        return


def _start(command: str, args) -> None:
    if _state["helper"] is not None or _state["in_helper"] or not _enabled():
        return
    args = list(args)
    if "--help" in args or "-h" in args:
        return
    key = key_of(command, args)
    if _marker(key).exists():
        return
    from boresight._kernel_cache import shipped_for_this_numba

    if shipped_for_this_numba():
        return  # a wheel's kernels, or this CPU's compiled by its background job: none to compile ahead
    manifest = _manifest()
    if not manifest or not manifest.get("commands", {}).get(key):
        return
    import subprocess

    env = dict(os.environ, **{_ENV: "0"})
    # the command's compiles taken under the functions' locks first (they pass straight through until a helper
    # runs): a helper never runs beside a command that does not take them
    _state["lock_dir"] = _lock_dir()
    _wrap_all()
    try:
        helper = subprocess.Popen(
            [sys.executable, "-m", "boresight._compile_ahead", "run", key, str(os.getpid())],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            env=env,
            start_new_session=True,  # a Ctrl-C at the terminal is for the command; it stops the helper itself
        )
    except (OSError, ValueError):
        return
    _state["helper"] = helper
    import atexit

    atexit.register(_stop_helper)


def _stop_helper() -> None:
    helper = _state["helper"]
    if helper is not None and helper.poll() is None:
        with contextlib.suppress(OSError):
            helper.terminate()  # the helper finishes a cache file it is writing, then exits


def _helper_alive() -> bool:
    helper = _state["helper"]
    if _state["in_helper"]:
        return True
    return helper is not None and helper.poll() is None


def _lock_path(disp):
    import hashlib

    try:
        name = disp._cache._cache_file._index_path
    except AttributeError:
        name = f"{disp.py_func.__module__}.{disp.py_func.__qualname__}"
    return _state["lock_dir"] / f"{hashlib.sha1(str(name).encode()).hexdigest()[:20]}.lock"


@contextlib.contextmanager
def _function_lock(disp, blocking: bool = True):
    """The lock of *disp*'s function shared by the command and its helper; yields False when *blocking* is
    False and the other process holds it (or the lock file cannot be opened: the helper then leaves that
    function to the command, and the command compiles it as it would without a helper)."""
    import fcntl

    try:
        f = open(_lock_path(disp), "a+b")  # noqa: SIM115 - closed below, after the unlock
    except OSError:
        yield blocking
        return
    with f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | (0 if blocking else fcntl.LOCK_NB))
        except BlockingIOError:
            yield False
            return
        try:
            yield True
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def watch(disp, module: str, name: str, build: str | None) -> None:
    """Called by :mod:`boresight._numba` for each dispatcher it makes: remembered, and its compiles taken under the
    function's lock while a helper runs (at once if one already does)."""
    _dispatchers.append((disp, module, name, build))
    if _state["lock_dir"] is not None:
        _wrap(disp, f"{module}.{name}", build)
    if os.environ.get(_RECORD_ENV):
        _record_start()


def _wrap_all() -> None:
    for disp, module, name, build in _dispatchers:
        _wrap(disp, f"{module}.{name}", build)


def _wrap(disp, function: str, build: str | None) -> None:
    if "compile" in vars(disp):
        return
    compile_ = disp.compile
    who = "helper" if _state["in_helper"] else "command"

    def compile(sig):
        misses = sum(disp._cache_misses.values())
        if _helper_alive():
            with _function_lock(disp):
                entry = compile_(sig)
        else:
            entry = compile_(sig)
        if sum(disp._cache_misses.values()) > misses:
            _log(f"{who} compiled {function} ({build})")
        return entry

    disp.compile = compile
    disp._boresight_compile = (
        compile_  # the unlocked one (the helper's own entries hold the lock already)
    )


# --- recording --------------------------------------------------------------------------------------------------

_recorder: dict = {}


def _record_start() -> None:
    """In a process run with $BORESIGHT_COMPILE_AHEAD_RECORD: append each boresight kernel it compiles to that file
    (one JSON line each, in the order the compiles finish)."""
    if _recorder:
        return
    from numba.core import event

    path = os.environ[_RECORD_ENV]

    class _Recorder(event.Listener):
        def on_start(self, ev):
            pass

        def on_end(self, ev):
            disp = ev.data["dispatcher"]
            for d, module, name, build in _dispatchers:
                if d is disp:
                    break
            else:
                return
            import base64
            import json
            import pickle

            args = tuple(ev.data["args"])
            line = {
                "function": f"{module}.{name}",
                "build": build,
                "types": ", ".join(str(a) for a in args),
                "args": base64.b64encode(pickle.dumps(args)).decode(),
            }
            with open(path, "a") as f:
                f.write(json.dumps(line) + "\n")

    _recorder["listener"] = _Recorder()
    event.register("numba:compile", _recorder["listener"])


def record(out=MANIFEST) -> dict:
    """Run each of :data:`SCENARIOS` in a process of its own with an empty kernel cache, and write what each
    compiled into *out* (the package's manifest by default)."""
    import json
    from pathlib import Path
    import subprocess
    import tempfile

    import numba

    commands: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        sample = f"{tmp}/s"

        def run(scenario, record_to=None):
            args = [a.format(tmp=tmp, sample=sample) for a in scenario]
            env = dict(os.environ, **{_ENV: "0", "NUMBA_CACHE_DIR": tempfile.mkdtemp(dir=tmp)})
            if args[0] in _SIZED:  # what they compile when a user's job is large enough for numba
                env[SMALL_JOB_ENV] = "0"
            if record_to:
                env[_RECORD_ENV] = str(record_to)
            subprocess.run(
                [sys.executable, "-m", "boresight", *args],
                check=True,
                env=env,
                cwd=tmp,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
            return args

        for scenario in PREPARE:
            run(scenario)
        for scenario in SCENARIOS:
            rec = Path(tmp) / "record.jsonl"
            rec.unlink(missing_ok=True)
            args = run(scenario, rec)
            entries = [json.loads(x) for x in rec.read_text().splitlines()] if rec.exists() else []
            key = key_of(args[0], args[1:])
            commands[key] = entries
            print(f"{key}: {len(entries)} kernels", file=sys.stderr)
    manifest = {
        "about": "kernels each command compiles on its first run, in order: boresight/_compile_ahead.py",
        "numba": numba.__version__,
        "python": f"{sys.version_info[0]}.{sys.version_info[1]}",
        "commands": commands,
    }
    Path(out).write_text(json.dumps(manifest, indent=1) + "\n")
    return manifest


# --- the helper -------------------------------------------------------------------------------------------------


def _log(msg: str) -> None:
    path = os.environ.get(_LOG_ENV)
    if path:
        import time

        with open(path, "a") as f:
            f.write(f"{msg} at {time.time():.3f}\n")


def _resolve(function: str, build: str | None):
    import importlib

    module, name = function.rsplit(".", 1)
    obj = getattr(importlib.import_module(module), name)
    obj = getattr(obj, build) if build else obj
    return getattr(
        obj, "boresight_dispatcher", obj
    )  # a kernel made before numba was loaded: its dispatcher


def _save_whole() -> None:
    """Let a cache file being written be finished before SIGTERM ends the helper (numba writes to a temporary
    name, then renames)."""
    import signal

    from numba.core import caching

    cls = getattr(caching, "IndexDataCacheFile", None)
    save = getattr(cls, "save", None)
    if save is None:
        return

    def whole(self, key, data):
        signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGTERM})
        try:
            return save(self, key, data)
        finally:
            signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGTERM})

    cls.save = whole


def _write_marker(key: str, kernels: int) -> None:
    import json

    marker = _marker(key)
    with contextlib.suppress(OSError):
        marker.parent.mkdir(parents=True, exist_ok=True)
        marker.write_text(json.dumps({"key": key, "kernels": kernels}) + "\n")


def _compile_entry(entry, disp, args) -> int:
    """Compile (or load) one entry under its lock; 1 when it is in the cache after."""
    hits = sum(disp._cache_hits.values())
    try:
        disp._boresight_compile(args)
    except Exception as exc:
        _log(f"failed {entry['function']}: {exc}")
        return 0
    how = "loaded" if sum(disp._cache_hits.values()) > hits else "compiled"
    _log(f"helper {how} {entry['function']} ({entry['build']})")
    return 1


def run_helper(key: str, parent: int) -> int:
    """The helper: compile *key*'s list from its end; then write the marker (every entry is in the cache, or being
    compiled by the command)."""
    import base64
    import pickle

    with contextlib.suppress(OSError):
        os.nice(10)
    manifest = _manifest()
    import numba

    if not manifest or manifest.get("numba") != numba.__version__:
        _log("the list was recorded with another numba: nothing done, and no helper in later runs")
        _write_marker(key, 0)
        return 0
    entries = manifest["commands"].get(key, [])
    _state.update(in_helper=True, lock_dir=_lock_dir())
    _wrap_all()
    _save_whole()
    done = 0
    busy = []
    for entry in reversed(entries):
        if os.getppid() != parent:
            _log("the command ended: stopped")
            return 0
        try:
            disp = _resolve(entry["function"], entry["build"])
            args = pickle.loads(base64.b64decode(entry["args"]))
        except Exception as exc:  # a renamed kernel: the list is stale; the command compiles it
            _log(f"skipped {entry['function']}: {exc}")
            continue
        _wrap(disp, entry["function"], entry["build"])
        with _function_lock(disp, blocking=False) as mine:
            if not mine:
                _log(f"busy {entry['function']} ({entry['build']})")
                busy.append(entry)
                continue
            done += _compile_entry(entry, disp, args)
    # the command is compiling the rest: later runs need no helper
    if done + len(busy) == len(entries):
        _write_marker(key, len(entries))
    _log(f"done {done}/{len(entries)}, {len(busy)} by the command")
    return 0


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["run"] and len(argv) == 3:
        try:
            return run_helper(argv[1], int(argv[2]))
        except (
            Exception
        ) as exc:  # never a traceback from the helper: the command compiles what is missing
            _log(f"helper failed: {exc!r}")
            return 0
    if argv[:1] == ["record"]:
        record(argv[1] if len(argv) > 1 else MANIFEST)
        return 0
    print("usage: python -m boresight._compile_ahead record [FILE]", file=sys.stderr)
    return 2


if __name__ == "__main__":
    raise SystemExit(main())
