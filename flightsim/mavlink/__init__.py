"""The simulator's ArduPlane-compatible MAVLink endpoint (flightsim.mavlink.endpoint)."""
