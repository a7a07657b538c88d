"""One router per concern: API (health, state, modes, safety) and the websocket."""
