"""TREP operator console (SPEC §11): the shared vocabulary here, then in one-way
layers plant/ ← control/ ← recording/ ← console/, with tools/ on top."""

import os

# Only `trep render` draws with MuJoCo (the 3D view is viser's): everything else skips
# loading its GL stack.  Marked as ours, so the renderer may choose (render/gl.py).
if "MUJOCO_GL" not in os.environ:
    os.environ["MUJOCO_GL"] = "disable"
    os.environ["TREP_GL_DEFAULTED"] = "1"
