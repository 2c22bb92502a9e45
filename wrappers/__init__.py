"""Reward plugins that replace an env's reward with one learned from demonstrations (``stagegym.wrappers``)."""
