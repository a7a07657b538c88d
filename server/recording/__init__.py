"""Session recordings (SPEC §7): the store, the writer fed by the loop, the CSV and
MCAP exports, and the way back to operator input for replay."""
