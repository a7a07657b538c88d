"""TREP operator console (SPEC §11): the shared vocabulary here, then in one-way
layers plant/ ← control/ ← recording/ ← console/, with tools/ on top."""

import os

# Nothing here renders with MuJoCo (the 3D view is viser's): skip loading its GL stack.
os.environ.setdefault("MUJOCO_GL", "disable")
