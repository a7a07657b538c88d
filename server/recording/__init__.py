"""Session recordings (SPEC §7): the store, the writer fed by the loop, exports."""
