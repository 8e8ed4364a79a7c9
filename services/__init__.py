"""The online services (teleop, policy server, supervisor) and their shared Zenoh fabric."""
