"""The algorithm: scalarisation, losses, networks, replay, the update and the jitted loop."""
