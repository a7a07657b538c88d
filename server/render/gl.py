"""Which headless OpenGL MuJoCo's renderer runs on, chosen before mujoco is imported
(it reads MUJOCO_GL once): EGL where Mesa's EGL is installed, else OSMesa."""

from __future__ import annotations

import ctypes.util
import os

from server.errors import TrepError

PACKAGES = "libegl1 libgl1-mesa-dri (EGL), or libosmesa6 (OSMesa)"


class RenderError(TrepError):
    """A video cannot be made; the message says what to do."""


def choose_gl() -> str:
    """MUJOCO_GL as given, or the first headless platform whose library loads."""
    given = os.environ.get("MUJOCO_GL")
    if given and not (given == "disable" and os.environ.get("TREP_GL_DEFAULTED")):
        return given
    for name, lib in (("egl", "EGL"), ("osmesa", "OSMesa")):
        if ctypes.util.find_library(lib):
            os.environ["MUJOCO_GL"] = name
            if name == "egl":
                os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
            return name
    raise RenderError(
        f"no headless OpenGL for MuJoCo's renderer: install Debian's {PACKAGES} "
        "(make test installs them)"
    )


def ensure_context_class() -> None:
    """MuJoCo imported with its GL disabled (every trep process but render's, server/
    __init__.py) has no context class: load the headless one now.  PyOpenGL has not
    been imported then, so it can still take EGL's platform."""
    import importlib

    from mujoco.rendering.classic import gl_context

    if getattr(gl_context, "GLContext", None) is not None:
        return
    errors = []
    for name in ("egl", "osmesa"):
        if name == "egl":
            os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
        try:
            gl_context.GLContext = importlib.import_module(f"mujoco.{name}").GLContext
            return
        except (ImportError, OSError, AttributeError) as exc:
            errors.append(f"{name}: {exc}")
    raise RenderError(
        f"no headless OpenGL for MuJoCo's renderer ({'; '.join(errors)}): "
        f"install Debian's {PACKAGES}"
    )
