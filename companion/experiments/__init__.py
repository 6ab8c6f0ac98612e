"""`companion experiment` (the paper's simulations, the pass study) and `companion campaign`."""
