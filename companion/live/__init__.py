"""`companion run`: the live application (bundled sim or a real autopilot), and `make demo`."""
