"""The per-tick path is compiled (SPEC §9, §11): numba, cached once per machine.

numba keys its cache on the file of each function only, so an edited callee in
another module would leave its callers' cached code stale.  The cache folder is
therefore named by a hash of every compiled source (plant/, control/, this file):
any edit compiles afresh, an unchanged tree loads in a fraction of a second.
"""

from __future__ import annotations

import hashlib
import logging
import os
import shutil
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)

_HERE = Path(__file__).resolve().parent
_SOURCES = sorted(
    [_HERE / "jit.py", _HERE / "signals.py", *(_HERE / "plant").glob("*.py"),
     *(_HERE / "control").glob("*.py")]
)  # fmt: skip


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
        old = sorted((d for d in keep.parent.iterdir() if d != keep and d.is_dir()),
                     key=lambda d: d.stat().st_mtime)  # fmt: skip
        for d in old[: max(len(old) - most, 0)]:
            shutil.rmtree(d, ignore_errors=True)
    except OSError:
        pass


CACHE_DIR = _cache_dir()
_prune(CACHE_DIR)
os.environ["NUMBA_CACHE_DIR"] = str(CACHE_DIR)  # read by numba's import and its reloads

import numba  # noqa: E402  (after the cache folder is set)

numba.config.CACHE_DIR = str(CACHE_DIR)  # for a numba imported before this module


def jit(fn: Callable[..., Any]) -> Any:
    """Compiled in nopython mode, cached, the GIL released (a replay's writer thread
    runs beside it)."""
    return numba.njit(cache=True, nogil=True)(fn)


def jit_inline(fn: Callable[..., Any]) -> Any:
    """`jit`, its body inlined into each compiled caller (no call, no copies of the
    tuples it takes and returns)."""
    return numba.njit(cache=True, nogil=True, inline="always")(fn)


def report_compile(what: str, seconds: float, dispatchers: list[Any]) -> None:
    """Say whether the first call compiled (once per machine) or loaded the cache."""
    misses = sum(sum(d.stats.cache_misses.values()) for d in dispatchers)
    if misses:
        log.info(
            "compiled %s in %.1f s (once per machine and source version; cached in %s)",
            what, seconds, CACHE_DIR,
        )  # fmt: skip
    else:
        log.debug("loaded %s from the compile cache in %.2f s", what, seconds)


def cached(dispatchers: list[Any]) -> bool:
    """Whether these functions of this source version are compiled on this machine
    (numba names each function's cache index after it)."""
    if not CACHE_DIR.is_dir():
        return False
    names = {p.name for p in CACHE_DIR.rglob("*.nbi")}
    return all(any(f".{d.py_func.__name__}-" in n for n in names) for d in dispatchers)


_timing = [0]  # timed_first_call calls running (one inside another says nothing)


def timed_first_call(what: str, dispatchers: list[Any], call: Callable[[], Any]) -> float:
    """Run `call` (the first call of compiled code in this process), telling the
    user when it compiles: that takes a while once, then never again."""
    outer = _timing[0] == 0
    if outer and not cached(dispatchers):
        log.info("compiling %s for this machine (once; about a minute)…", what)
    _timing[0] += 1
    t0 = time.perf_counter()
    try:
        call()
    finally:
        _timing[0] -= 1
    seconds = time.perf_counter() - t0
    if outer:
        report_compile(what, seconds, dispatchers)
    return seconds
