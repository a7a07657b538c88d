"""Identification (SPEC §14): the model fitted to the robot, on mujoco.sysid."""
