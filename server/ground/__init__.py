"""Ground control (SPEC §12): the space link's emulation, the twin, the phantom, the plan desk."""
