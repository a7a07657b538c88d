"""server/jit.py: the library built ahead of time is found again only for the same
sources, CPU and libraries, and a machine that cannot build it is told what to do."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np

from server import jit
from server.control import tick as tk

DEMO = Path(__file__).resolve().parents[1] / "server" / "tools" / "data" / "demo-input.csv"


def test_the_library_is_named_for_what_it_was_built_with(monkeypatch):
    here = jit.library_path(tk.LIBRARY)
    assert here.parent == jit.CACHE_DIR and here.is_file()  # the suite's warm-up built it
    jit._build_tag.cache_clear()
    try:
        monkeypatch.setattr(np, "__version__", "0.0.0")  # another numpy: another build
        assert jit.library_path(tk.LIBRARY) != here
    finally:
        monkeypatch.undo()
        jit._build_tag.cache_clear()
    assert jit.library_path(tk.LIBRARY) == here


def test_a_loaded_library_is_not_rebuilt():
    def refuse():
        raise AssertionError("built again")

    lib = jit.build_library(tk.LIBRARY, "the control tick", refuse)
    assert {"run_sim", "tick_sim", "tick_hardware"} <= set(dir(lib))


def test_a_machine_without_a_c_compiler_is_told_what_to_install(tmp_path):
    """The numba cache copied (so only the library is missing), the C compiler gone:
    the replay fails with what to install, and writes nothing."""
    root = tmp_path / "cache"
    shutil.copytree(jit.CACHE_DIR, root / jit.CACHE_DIR.name,
                    ignore=shutil.ignore_patterns("*.so", "*.lock"))  # fmt: skip
    env = dict(os.environ, TREP_JIT_CACHE=str(root), CC=str(tmp_path / "no-such-cc"))
    out = tmp_path / "o.csv"
    trep = shutil.which("trep") or str(Path(sys.executable).with_name("trep"))
    proc = subprocess.run(
        [trep, "replay", str(DEMO), "--preset", "sc", "--out", str(out), "-q"],
        capture_output=True, text=True, env=env, timeout=600, check=False,
    )  # fmt: skip
    assert proc.returncode != 0
    assert "needs a C compiler" in proc.stderr and "apt-get install gcc" in proc.stderr
    assert "Traceback" not in proc.stderr
    assert not out.exists() and not list(tmp_path.glob(".o.csv.*"))
