"""TREP operator console (SPEC §11): the shared vocabulary here, then in one-way
layers plant/ ← control/ ← recording/ ← console/, with tools/ on top."""
