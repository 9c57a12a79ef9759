"""Compiled kernels shipped in the wheel: a first run that loads machine code instead of compiling it.

numba keys its disk cache on the source file's **content** (a SHA-256 of the ``.py`` file), the function's byte
code, the argument types, numba's version and the CPU target (LLVM's CPU name and feature string).  So machine code
compiled from the released sources is valid wherever the same sources, Python minor version and numba version run
on a CPU that has the target's instructions.  The wheel ships such code, in ``boresight/_kernels/``, for two portable
targets:

* ``x86-64-v3`` (Haswell / Zen 1 and later: AVX2, FMA, BMI2), and
* ``generic`` (any x86-64), for older CPUs,

for every kernel the Quick-start commands compile (the list of :mod:`boresight._compile_ahead`, all commands).

**How a process picks its target** (:func:`import_numba`, before its first compile): in the default mode
(``BORESIGHT_KERNELS=auto``), while the kernels have not been compiled for this machine's own CPU yet, it compiles
and loads for the best shipped target the CPU has, so its kernels come from the wheel; a command-line run then
starts one background process, at the lowest priority, that compiles the same kernels for this CPU into the user's
kernel cache (numba's: beside the package if it is writable, else ``NUMBA_CACHE_DIR`` or the user's cache
directory) and, when all are there, writes a marker; from the next run on, the process uses this CPU's own target
(the code numba would have compiled without any of this).  Either way a kernel not shipped compiles as it always
did, for the process's target.  Nothing changes a result beyond the last bits a CPU target may change (FMA
contraction and vector width), which every test bounds in physical units (tests/test_kernels.py, the CI run under
``NUMBA_CPU_NAME=generic``).

``BORESIGHT_KERNELS=host`` never uses the shipped kernels (compile for this CPU at once, as before);
``BORESIGHT_KERNELS=shipped`` always does and never starts the background compile.  A process that imported numba
before boresight, or set ``NUMBA_CPU_NAME`` / ``NUMBA_CPU_FEATURES`` itself, keeps its target (the shipped code is
still used where that target is one of the shipped ones, e.g. ``NUMBA_CPU_NAME=generic``).  Another numba or Python
than the wheel was built with finds no shipped code it can use and compiles, as without it.

The shipped directory is made by ``python -m boresight._kernel_cache build`` before the wheel is built
(docs/performance.md, "Issue 45: a first run from the wheel"); ``python -m boresight._kernel_cache status`` says what
a process would use.

This module imports nothing heavy until :func:`import_numba` is called (by :mod:`boresight._numba`).
"""

from __future__ import annotations

import contextlib
import os
import sys

__all__ = ["import_numba", "attach", "status", "shipped_for_this_numba", "SHIPPED", "TARGETS"]

#: the package's directory, and where the wheel's kernels are (absent in a source tree until ``build`` is run)
PACKAGE = os.path.dirname(os.path.abspath(__file__))
SHIPPED = os.path.join(PACKAGE, "_kernels")
#: the shipped targets, best first, each with the /proc/cpuinfo flags it needs (x86-64-v3: the psABI's level 3)
TARGETS = (
    ("x86-64-v3", ("avx", "avx2", "bmi1", "bmi2", "f16c", "fma", "abm", "movbe", "xsave")),
    ("generic", ()),
)
_MODE_ENV = "BORESIGHT_KERNELS"
_MODES = ("auto", "host", "shipped")

#: this process: the target it chose (None: numba's default, this CPU), why, whether the shipped code is layered
#: under its cache, whether it runs a command line, and the background job it started
_state: dict = {"target": None, "why": "", "shipped": False, "cli": False, "job": None}


def _mode() -> str:
    mode = os.environ.get(_MODE_ENV, "auto").strip().lower() or "auto"
    return mode if mode in _MODES else "auto"


def _info() -> dict | None:
    """The shipped directory's ``info.json`` (numba and Python it was built with, its targets), or None."""
    import json

    try:
        with open(os.path.join(SHIPPED, "info.json"), encoding="utf-8") as f:
            return json.load(f)
    except (OSError, ValueError):
        return None


def shipped_for_this_numba() -> bool:
    """Whether this process will use the shipped kernels (told without importing numba: its installed version)."""
    if _mode() == "host" or "NUMBA_CPU_NAME" in os.environ or "NUMBA_CPU_FEATURES" in os.environ:
        return False
    info = _info()
    if info is None or info.get("python") != f"{sys.version_info[0]}.{sys.version_info[1]}":
        return False
    from importlib import metadata

    try:
        return metadata.version("numba") == info.get("numba")
    except metadata.PackageNotFoundError:
        return False


def _cpu_flags() -> set[str] | None:
    """This CPU's feature flags from /proc/cpuinfo (Linux); None where they cannot be read."""
    try:
        with open("/proc/cpuinfo", encoding="ascii", errors="replace") as f:
            for line in f:
                if line.startswith("flags"):
                    return set(line.split(":", 1)[1].split())
    except OSError:
        return None
    return None


def _best_target(shipped: list[str]) -> str | None:
    import platform

    if platform.machine().lower() not in ("x86_64", "amd64"):
        return None
    flags = _cpu_flags()
    for name, needs in TARGETS:
        if name in shipped and (not needs or (flags is not None and flags.issuperset(needs))):
            return name
    return None


def cache_root():
    """Where this process's markers go: beside its kernel cache (a Path)."""
    from pathlib import Path

    root = os.environ.get("NUMBA_CACHE_DIR")
    if root:
        return Path(root)
    base = Path(PACKAGE) / "__pycache__"
    if os.access(base if base.exists() else base.parent, os.W_OK):
        return base
    return Path.home() / ".cache" / "boresight"


def _host_marker():
    """The marker that this CPU's own kernels are compiled (keyed by boresight, numba, Python and the CPU)."""
    import hashlib

    from llvmlite import binding as ll
    import numba
    from numba.core.codegen import get_host_cpu_features

    from boresight import __version__

    name = " ".join(
        [
            __version__,
            numba.__version__,
            f"py{sys.version_info[0]}.{sys.version_info[1]}",
            ll.get_host_cpu_name(),
            get_host_cpu_features(),
        ]
    )
    return (
        cache_root() / f"boresight-host-kernels-{hashlib.sha1(name.encode()).hexdigest()[:16]}.done"
    )


def import_numba():
    """numba, imported with this process's target chosen (see the module's doc); returns the module."""
    import numba
    from numba.core import registry

    # numba makes its CPU target (LLVM's target machine) with its first compiled function's decoration: a
    # target is chosen only before that, so that code and cache keys say the same target
    fresh = "_toplevel_target_context" not in vars(registry.cpu_target)
    with contextlib.suppress(
        Exception
    ):  # the target is an optimisation: numba's default is always right
        _choose(numba, fresh)
    return numba


def _choose(numba, fresh: bool) -> None:
    mode = _mode()
    info = _info()
    usable = (
        info is not None
        and info.get("numba") == numba.__version__
        and info.get("python") == f"{sys.version_info[0]}.{sys.version_info[1]}"
    )
    if mode == "host" or not usable:
        _state["why"] = (
            "BORESIGHT_KERNELS=host" if mode == "host" else "no shipped kernels for this numba"
        )
        return
    _state["shipped"] = True
    from numba.core import config

    if not fresh or "NUMBA_CPU_NAME" in os.environ or "NUMBA_CPU_FEATURES" in os.environ:
        _state["why"] = (
            "the target was set before boresight (NUMBA_CPU_NAME, or numba imported first)"
        )
        return
    if mode == "auto" and _host_marker().exists():
        _state["why"] = "this CPU's own kernels are compiled"
        return
    target = _best_target(list(info.get("targets", [])))
    if target is None:
        _state["why"] = "no shipped target this CPU runs"
        return
    config.CPU_NAME = target
    config.CPU_FEATURES = ""
    _state.update(
        target=target, why=f"shipped kernels ({target}) until this CPU's own are compiled"
    )
    if mode == "auto" and _state["cli"]:
        start_host_job()


def attach(disp) -> None:
    """Layer the shipped kernels of *disp*'s function under its cache: a load looks in the user's cache first,
    then in the wheel's; a save goes to the user's (called by :mod:`boresight._numba` for each dispatcher)."""
    if not _state["shipped"]:
        return
    cache = getattr(disp, "_cache", None)
    own = getattr(cache, "_cache_file", None)
    if own is None or isinstance(own, _Layered):
        return
    import inspect

    folder = os.path.dirname(os.path.abspath(inspect.getfile(disp.py_func)))
    shipped = os.path.join(SHIPPED, os.path.relpath(folder, PACKAGE))
    if not os.path.isdir(shipped):
        return
    from numba.core.caching import IndexDataCacheFile

    base = own._index_name[: -len(".nbi")]
    cache._cache_file = _Layered(own, IndexDataCacheFile(shipped, base, own._source_stamp))


class _Layered:
    """A function's cache file: the user's (read and written) over the wheel's (read only)."""

    def __init__(self, own, shipped):
        self.own = own
        self.shipped = shipped

    @property
    def _index_path(self):
        return self.own._index_path

    @property
    def _index_name(self):
        return self.own._index_name

    def load(self, key):
        data = self.own.load(key)
        if data is None:
            with contextlib.suppress(Exception):  # a damaged shipped file: compile, as without one
                data = self.shipped.load(key)
        return data

    def save(self, key, data):
        return self.own.save(key, data)

    def flush(self):
        return self.own.flush()


# --- the background compile for this CPU ------------------------------------------------------------------------


def command_line() -> None:
    """Called by the command line before a command runs: this process may start the background compile."""
    _state["cli"] = True


def start_host_job() -> None:
    """Start the background process that compiles this CPU's own kernels (one per cache: a lock file)."""
    if _state["job"] is not None or (os.cpu_count() or 1) < 2:
        return
    import subprocess

    env = dict(os.environ, **{_MODE_ENV: "host", "BORESIGHT_COMPILE_AHEAD": "0"})
    for name in ("NUMBA_CPU_NAME", "NUMBA_CPU_FEATURES", "BORESIGHT_COMPILE_AHEAD_RECORD"):
        env.pop(name, None)  # this CPU's target; and the command's record is the command's
    try:
        _state["job"] = subprocess.Popen(
            [sys.executable, "-m", "boresight._kernel_cache", "host"],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            env=env,
            start_new_session=True,  # outlives the command: its work is for the next run
        )
    except (OSError, ValueError):
        return


#: the kernels each Quick-start command compiles (recorded by ``python -m boresight._compile_ahead record``)
MANIFEST = os.path.join(PACKAGE, "data", "first_run_kernels.json")


def _entries(commands=None) -> list[dict]:
    """The recorded kernels of *commands* (all when None), each once."""
    import json

    try:
        with open(MANIFEST, encoding="utf-8") as f:
            manifest = json.load(f)
    except (OSError, ValueError):
        manifest = {}
    seen, out = set(), []
    for key, entries in manifest.get("commands", {}).items():
        if commands is not None and key not in commands:
            continue
        for e in entries:
            k = (e["function"], e["build"], e["types"])
            if k not in seen:
                seen.add(k)
                out.append(e)
    return out


def compile_entries(entries) -> tuple[int, int]:
    """Compile (or load) each entry in this process's target; (loaded, compiled)."""
    import base64
    import importlib
    import pickle

    loaded = compiled = 0
    for e in entries:
        try:
            module, name = e["function"].rsplit(".", 1)
            disp = getattr(importlib.import_module(module), name)
            disp = getattr(disp, e["build"]) if e["build"] else disp
            disp = getattr(
                disp, "boresight_dispatcher", disp
            )  # made before numba was loaded: its dispatcher
            args = pickle.loads(base64.b64decode(e["args"]))
        except Exception:  # noqa: BLE001 - a renamed kernel: the list is stale; that kernel compiles on use
            continue
        hits = sum(disp._cache_hits.values())
        disp.compile(args)
        if sum(disp._cache_hits.values()) > hits:
            loaded += 1
        else:
            compiled += 1
    return loaded, compiled


def run_host_job() -> int:
    """The background job: every kernel the wheel shipped, compiled for this CPU, then the marker."""
    import fcntl

    with contextlib.suppress(OSError):
        os.nice(19)
    root = cache_root()
    root.mkdir(parents=True, exist_ok=True)
    with open(root / "boresight-host-kernels.lock", "a+b") as lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return 0  # another process is at it
        numba = import_numba()
        del numba
        if _state["target"] is not None:
            return 0
        shipped = (_info() or {}).get(
            "commands"
        )  # what the wheel shipped: "all", or a list of commands
        entries = _entries(set(shipped) if isinstance(shipped, list) else None)
        compile_entries(entries)
        _host_marker().write_text(f"{len(entries)} kernels\n")
    return 0


# --- building the shipped directory -----------------------------------------------------------------------------


def build(out=SHIPPED, targets=None, commands=None) -> dict:
    """Compile every recorded kernel (of *commands*, all when None) for each of *targets* (all of
    :data:`TARGETS` when None), one process per target, and write them with an ``info.json`` into *out*."""
    import json
    from pathlib import Path
    import shutil
    import subprocess
    import tempfile

    import numba
    from numba.core.caching import IndexDataCacheFile, _CacheLocator

    targets = list(targets or [t for t, _ in TARGETS])
    out = Path(out)
    with tempfile.TemporaryDirectory() as tmp:
        jobs = []
        for t in targets:
            env = dict(
                os.environ,
                NUMBA_CPU_NAME=t,
                NUMBA_CPU_FEATURES="",
                NUMBA_CACHE_DIR=f"{tmp}/{t}",
                **{_MODE_ENV: "host", "BORESIGHT_COMPILE_AHEAD": "0"},
            )
            argv = [sys.executable, "-m", "boresight._kernel_cache", "compile", *(commands or [])]
            jobs.append(subprocess.Popen(argv, env=env))
        if any(j.wait() != 0 for j in jobs):
            raise RuntimeError("compiling the shipped kernels failed (see above)")
        if out.exists():
            shutil.rmtree(out)
        files = 0
        for folder, _, names in os.walk(PACKAGE):
            if "__pycache__" in folder or folder.startswith(str(out)):
                continue
            py = [n for n in names if n.endswith(".py")]
            if not py:
                continue
            sub = _CacheLocator.get_suitable_cache_subpath(os.path.join(folder, py[0]))
            dest = out / os.path.relpath(folder, PACKAGE)
            for t in targets:
                src = Path(tmp) / t / sub
                if not src.is_dir():
                    continue
                for index in src.glob("*.nbi"):
                    base = index.name[: -len(".nbi")]
                    stamp = _stamp_of(index)
                    theirs = IndexDataCacheFile(str(src), base, stamp)
                    dest.mkdir(parents=True, exist_ok=True)
                    ours = IndexDataCacheFile(str(dest), base, stamp)
                    for key in theirs._load_index():
                        ours.save(key, theirs.load(key))
                        files += 1
        info = {
            "about": "kernels compiled ahead for the wheel: boresight/_kernel_cache.py",
            "numba": numba.__version__,
            "python": f"{sys.version_info[0]}.{sys.version_info[1]}",
            "targets": targets,
            "commands": sorted(commands) if commands else "all",
            "kernels": files,
        }
        out.mkdir(parents=True, exist_ok=True)
        (out / "info.json").write_text(json.dumps(info, indent=1) + "\n")
    return info


def wheel(dist, targets=None, commands=None):
    """Build the release wheel into *dist* from this source tree (a Path to the wheel): the tree's files copied
    aside (the tracked and the new, not the ignored), the kernels built into the copy (:func:`build`), then
    ``pip wheel`` on it — the source tree itself is left as it was (no shipped kernels: it compiles for its CPU)."""
    from pathlib import Path
    import subprocess
    import tempfile

    root = Path(PACKAGE).parents[1]
    if not (root / "pyproject.toml").exists():
        raise RuntimeError(
            f"{root} is not a source tree (no pyproject.toml): a wheel is built from one"
        )
    dist = Path(dist).resolve()
    with tempfile.TemporaryDirectory() as tmp:
        tree = Path(tmp) / "tree"
        _copy_tree(root, tree)
        env = dict(os.environ, PYTHONPATH=str(tree / "src"))
        for name in ("NUMBA_CPU_NAME", "NUMBA_CPU_FEATURES"):
            env.pop(name, None)
        argv = [sys.executable, "-m", "boresight._kernel_cache", "build"]
        argv += [f"--target={t}" for t in targets or ()]
        argv += [f"--command={c}" for c in commands or ()]
        subprocess.run(argv, env=env, check=True)
        before = set(dist.glob("boresight-*.whl")) if dist.exists() else set()
        subprocess.run(
            [
                sys.executable,
                "-m",
                "pip",
                "wheel",
                "--no-deps",
                "--no-build-isolation",
                "-q",
                "-w",
                str(dist),
                str(tree),
            ],
            check=True,
        )
    made = sorted(set(dist.glob("boresight-*.whl")) - before) or sorted(
        dist.glob("boresight-*.whl")
    )
    return made[-1]


def fresh_venv(dest, whl):
    """A new venv at *dest* with the wheel *whl* installed alone, its dependencies seen from this environment's
    site-packages (a ``.pth`` file: no download, and no editable install of this tree is seen); its python."""
    from pathlib import Path
    import site
    import subprocess

    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(dest)], check=True)
    py = Path(dest) / "bin" / "python"
    purelib = subprocess.run(
        [str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()
    Path(purelib, "_deps.pth").write_text("\n".join(site.getsitepackages()) + "\n")
    pip = [
        sys.executable,
        "-m",
        "pip",
        "--python",
        str(py),
        "install",
        "-q",
        "--no-deps",
        "--no-index",
    ]
    subprocess.run([*pip, str(whl)], check=True, capture_output=True)
    return py


def _copy_tree(root, dest) -> None:
    """*root*'s files as a clean clone has them, with the new files not ignored (git), else all but caches."""
    import shutil
    import subprocess

    try:
        names = subprocess.run(
            ["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
            cwd=root,
            capture_output=True,
            check=True,
        ).stdout.split(b"\0")
    except (OSError, subprocess.CalledProcessError):
        ignore = shutil.ignore_patterns(
            ".git", "__pycache__", "*.egg-info", "_kernels", "build", "dist"
        )
        shutil.copytree(root, dest, ignore=ignore)
        return
    for name in filter(None, names):
        src = root / os.fsdecode(name)
        if src.is_file():
            (dest / os.fsdecode(name)).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / os.fsdecode(name))


def _stamp_of(index) -> object:
    import pickle

    with open(index, "rb") as f:
        pickle.load(f)  # numba's version
        stamp, _ = pickle.loads(f.read())
    return stamp


# --- what a process uses ----------------------------------------------------------------------------------------


def status() -> dict:
    """What this process's kernels come from: the target, why, whether shipped code is layered under the cache,
    the shipped directory's info and this CPU's marker."""
    numba = import_numba()
    from numba.core import config

    out = {
        "mode": _mode(),
        "target": config.CPU_NAME or "this CPU",
        "why": _state["why"],
        "shipped": _info(),
        "shipped_in_use": _state["shipped"],
        "host_kernels_compiled": False,
        "numba": numba.__version__,
    }
    with contextlib.suppress(Exception):
        out["host_kernels_compiled"] = _host_marker().exists()
    return out


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["host"]:
        try:
            return run_host_job()
        except Exception:  # noqa: BLE001 - never a traceback from a background job: kernels compile on use
            return 0
    if argv[:1] == ["compile"]:
        import_numba()
        loaded, compiled = compile_entries(_entries(set(argv[1:]) or None))
        print(f"{compiled} compiled, {loaded} loaded", file=sys.stderr)
        return 0
    if argv[:1] in (["build"], ["wheel"]):
        import argparse

        ap = argparse.ArgumentParser(prog=f"python -m boresight._kernel_cache {argv[0]}")
        ap.add_argument("--target", action="append", choices=[t for t, _ in TARGETS])
        ap.add_argument(
            "--command", action="append", help="a recorded command's key (default: all)"
        )
        if argv[0] == "build":
            ap.add_argument("--out", default=SHIPPED)
        else:
            ap.add_argument("-w", "--wheel-dir", default="dist")
        a = ap.parse_args(argv[1:])
        if argv[0] == "wheel":
            print(wheel(a.wheel_dir, a.target, a.command))
            return 0
        info = build(a.out, a.target, a.command)
        print(
            f"{info['kernels']} kernels for {', '.join(info['targets'])} in {a.out}",
            file=sys.stderr,
        )
        return 0
    if argv[:1] == ["status"]:
        import json

        print(json.dumps(status(), indent=1))
        return 0
    print(
        "usage: python -m boresight._kernel_cache wheel [--target T] [--command KEY] [-w DIR]"
        " | build [--target T] [--command KEY] [--out DIR] | status",
        file=sys.stderr,
    )
    return 2


if __name__ == "__main__":
    raise SystemExit(main())
