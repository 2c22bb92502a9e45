"""BODA: the Siamese Behavior-Outcome Dual Assessment reward (action module + environment-change module)."""
