"""Plant backends behind one interface (SPEC §3): the MuJoCo sim, later hardware."""
