"""The per-tick path is compiled (SPEC §9, §11): numba, once per machine.

Two forms of the same source:
- `jit` functions are numba's, compiled on first use and cached on disk: what tests,
  the bench and any Python caller of a controller use.  numba itself is imported only
  then (`numba_module`; its import and first use cost ~0.4 s).
- `build_library` compiles chosen entry points ahead of time into a small extension
  module (numba's pycc) loaded with no numba at all: the control tick the live loop
  and every replay call (control/tick.py).  The same LLVM code generation for this
  CPU gives the same bits as the `jit` form (tested).

numba keys its cache on the file of each function only, so an edited callee in
another module would leave its callers' cached code stale.  The cache folder is
therefore named by a hash of every compiled source (plant/, control/, this file):
any edit compiles afresh, an unchanged tree loads in a fraction of a second.
"""

from __future__ import annotations

import contextlib
import fcntl
import functools
import hashlib
import importlib.machinery
import importlib.util
import logging
import os
import platform
import shutil
import tempfile
import time
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path
from types import ModuleType
from typing import Any

from server.errors import TrepError

log = logging.getLogger(__name__)

_HERE = Path(__file__).resolve().parent.parent  # server/
_SOURCES = sorted(
    [
        *(_HERE / "jit").glob("*.py"),
        _HERE / "signals.py",
        *(_HERE / "plant").glob("*.py"),
        *(_HERE / "control").glob("*.py"),
    ]
)


def _cache_dir() -> Path:
    digest = hashlib.sha1()
    for path in _SOURCES:
        digest.update(path.name.encode())
        digest.update(path.read_bytes())
    root = os.environ.get("TREP_JIT_CACHE") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "trep", "numba"
    )
    return Path(root) / digest.hexdigest()[:16]


def _prune(keep: Path, most: int = 4) -> None:
    """Caches of older source versions go (a developer's machine collects them)."""
    try:
        old = sorted(
            (d for d in keep.parent.iterdir() if d != keep and d.is_dir()),
            key=lambda d: d.stat().st_mtime,
        )
        for d in old[: max(len(old) - most, 0)]:
            shutil.rmtree(d, ignore_errors=True)
    except OSError:
        pass


CACHE_DIR = _cache_dir()
_prune(CACHE_DIR)
os.environ["NUMBA_CACHE_DIR"] = str(CACHE_DIR)  # read by numba's import and its reloads

_numba: ModuleType | None = None
_on_load: list[Callable[[ModuleType], None]] = []


def numba_module() -> ModuleType:
    """numba, imported (and the extensions of `on_numba` registered) on first need."""
    global _numba
    if _numba is None:
        import numba

        numba.config.CACHE_DIR = str(CACHE_DIR)  # for a numba imported before this module
        _numba = numba
        for hook in _on_load:
            hook(numba)
    return _numba


def on_numba(hook: Callable[[ModuleType], None]) -> Callable[[ModuleType], None]:
    """Register a numba extension (an overload, an intrinsic) once numba is imported:
    before anything is compiled, never in a process that does not compile."""
    _on_load.append(hook)
    if _numba is not None:
        hook(_numba)
    return hook


class Compiled:
    """A function numba compiles (nopython, cached, the GIL released: a replay's writer
    thread runs beside it) on its first call, or when compiled code that calls it is
    compiled: numba types this object as the dispatcher (`_numba_type_`)."""

    def __init__(self, fn: Callable[..., Any], **options: Any) -> None:
        functools.update_wrapper(self, fn)
        self.py_func = fn
        self._options = options
        self._dispatcher: Any = None

    @property
    def dispatcher(self) -> Any:
        if self._dispatcher is None:
            njit = numba_module().njit
            self._dispatcher = njit(cache=True, nogil=True, **self._options)(self.py_func)
        return self._dispatcher

    @property
    def _numba_type_(self) -> Any:
        return self.dispatcher._numba_type_

    def __call__(self, *args: Any) -> Any:
        return self.dispatcher(*args)

    def __getattr__(self, name: str) -> Any:  # signatures, stats, targetoptions...
        if name.startswith("__"):
            raise AttributeError(name)
        return getattr(self.dispatcher, name)


def jit(fn: Callable[..., Any]) -> Any:
    """Compiled in nopython mode, cached, the GIL released."""
    return Compiled(fn)


def jit_inline(fn: Callable[..., Any]) -> Any:
    """`jit`, its body inlined into each compiled caller (no call, no copies of the
    tuples it takes and returns)."""
    return Compiled(fn, inline="always")


# -- ahead of time ------------------------------------------------------------------------

# name: (a `jit` function, the arguments its callers pass, one example of each caller)
Exports = dict[str, tuple[Any, list[tuple[Any, ...]]]]


@functools.cache
def _build_tag() -> str:
    """What a library is built for besides its sources: this CPU's features (it is
    compiled for "host"), numpy's C API and numba's code generation, so a cache folder
    shared with another machine, or kept across an upgrade, builds afresh."""
    import numpy

    digest = hashlib.sha1(numpy.__version__.encode())
    try:
        with open("/proc/cpuinfo", encoding="ascii", errors="replace") as fh:
            digest.update(
                next(
                    (ln for ln in fh if ln.startswith(("flags", "Features"))), platform.machine()
                ).encode()
            )
    except OSError:
        digest.update(platform.machine().encode())
    spec = importlib.util.find_spec("numba")  # (its version file: no import of numba)
    if spec is not None and spec.origin is not None:
        with contextlib.suppress(OSError):
            digest.update((Path(spec.origin).parent / "_version.py").read_bytes())
    return digest.hexdigest()[:8]


def library_path(name: str) -> Path:
    """Where the extension module `name` of this source version is built for this
    machine."""
    return CACHE_DIR / f"{name}-{_build_tag()}{importlib.machinery.EXTENSION_SUFFIXES[0]}"


def load_library(name: str) -> ModuleType | None:
    """The extension module `name` built for this source version, or None if it is not."""
    path = library_path(name)
    if not path.is_file():
        return None
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        return None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@contextlib.contextmanager
def _locked(path: Path) -> Iterator[None]:
    """One builder at a time across processes (the parallel replays of `trep compare`,
    a server and a replay started together): the others wait, then load its result."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("a") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def build_library(name: str, what: str, exports: Callable[[], Exports]) -> ModuleType:
    """The extension module `name` of this source version: loaded if built, else built
    now (once per machine and source version, announced) from `exports()`, each entry
    point compiled for the types of its example arguments, for this CPU."""
    module = load_library(name)
    if module is not None:
        return module
    with _locked(CACHE_DIR / "build.lock"):
        module = load_library(name)  # another process built it while this one waited
        if module is not None:
            return module
        log.info("compiling %s for this machine (once; about a minute)…", what)
        t0 = time.perf_counter()
        _compile(name, exports())
        log.info(
            "compiled %s in %.1f s (once per machine and source version; cached in %s)",
            what,
            time.perf_counter() - t0,
            CACHE_DIR,
        )
    module = load_library(name)
    if module is None:  # (the compiler wrote it elsewhere: a bug here, not the user's)
        raise TrepError(f"built {what} but found no {library_path(name)}")
    return module


def _compile(name: str, exports: Exports) -> None:
    numba = numba_module()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # pycc's pending deprecation; setuptools' notes
        import numba.pycc.compiler as pycc
        from numba.pycc import CC

        flags = pycc.Flags
        pycc.Flags = _no_gil_flags()  # pycc has no option for it (numba is pinned)
        # setuptools' compiler logs each command at INFO, and pycc sets its threshold
        # through the root logger: quiet while it builds, as the process had it after.
        root = logging.getLogger()
        level = root.level
        root.setLevel(logging.WARNING)
        with tempfile.TemporaryDirectory(dir=CACHE_DIR) as tmp:
            try:
                cc = CC(name)  # (it looks for the C compiler here)
                cc.output_dir = tmp
                cc.target_cpu = "host"  # what the `jit` form compiles for: the same bits
                for export, (fn, examples) in exports.items():
                    cc.export(export, _signature(numba, export, examples))(fn.py_func)
                cc.compile()
            except Exception as exc:  # a missing C compiler, most likely
                why = " ".join(str(exc).split())
                raise TrepError(
                    f"could not build the compiled tick ({type(exc).__name__}: {why}); it "
                    "needs a C compiler and Python's headers: apt-get install gcc python3-dev"
                ) from None
            finally:
                pycc.Flags = flags
                root.setLevel(level)
            built = Path(tmp) / f"{name}{importlib.machinery.EXTENSION_SUFFIXES[0]}"
            os.replace(built, library_path(name))


def _signature(numba: ModuleType, export: str, examples: list[tuple[Any, ...]]) -> Any:
    """The one signature of an export: an argument whose type differs between callers
    would be read wrongly by the library, which checks no types beyond its arrays'."""
    sigs = {numba.void(*(numba.typeof(a) for a in args)) for args in examples}
    if len(sigs) != 1:
        raise TypeError(f"{export}: its callers pass different types ({sigs}); export each")
    return sigs.pop()


def _no_gil_flags() -> type:
    from numba.core.compiler import Flags

    class NoGilFlags(Flags):
        """Each entry point lets go of the GIL, as `jit` functions do: a replay's writer
        thread formats the last piece while the next one is simulated."""

        def __init__(self, *args: Any, **kwargs: Any) -> None:
            super().__init__(*args, **kwargs)
            self.release_gil = True

    return NoGilFlags
