"""Recordings to video (SPEC §7): MuJoCo's offscreen renderer, an H.264 file."""
