"""`companion replay`: post-processed tracking of recorded video and telemetry."""
