"""TREP operator console: plant, controllers, replay and (later) the console server."""
