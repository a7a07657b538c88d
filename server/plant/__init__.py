"""Plant backends behind one interface (SPEC §3): the MuJoCo sim, the hardware over
UDP to the I/O box, and the emulator that plays the box.  Knows nothing of control."""
