"""Agents and planners that run on stagegym environments (``stagegym.baselines``)."""

from stagegym.baselines.base import Agent, Budget, EnvFactory, Policy

__all__ = ["Agent", "Budget", "EnvFactory", "Policy"]
