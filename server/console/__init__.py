"""The web process (SPEC §6): app, settings, console state, lease, auth, the control
process's supervisor, replay player, 3D view, typed messages and the routers."""
