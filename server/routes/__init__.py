"""One router per resource: missions, chat, observations, health."""
