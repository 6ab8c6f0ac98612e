"""The planner's option names, importable without its numerical core (configuration checks them
before any planner is built)."""

MODES = ("fast", "faithful")
TIE_BREAKS = ("none", "distance", "intercept", "mass")
MIXTURES = ("float32", "exact")
PLANNER_ESTIMATORS = ("piecewise-linear", "boers", "quadrature")
