"""Navigation policies: the classical baselines (go-to-goal, ORCA) and, later, learned ones."""
