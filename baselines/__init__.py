"""Agents and planners that run on stagegym environments (``stagegym.baselines``)."""
