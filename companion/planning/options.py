"""The planner's option names, importable without its numerical core (configuration checks them
before any planner is built)."""

MODES = ("fast", "faithful")
TIE_BREAKS = ("none", "distance", "intercept", "mass")
MIXTURES = ("float32", "exact")
PLANNER_ESTIMATORS = ("piecewise-linear", "boers", "quadrature")
# how the planner models the camera's pointing (``RhcConfig.pointing``): the fixed mount, the live
# look-at policy's gimbal attitude at each look, or pointing searched with the turns
POINTINGS = ("fixed", "look-at", "planned")
# the look-at policy's slew limit (deg/s): ``[companion] gimbal_rate_dps``'s default
GIMBAL_RATE_DPS = 30.0
