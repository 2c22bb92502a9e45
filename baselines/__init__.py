"""Agents and planners that run on stagegym environments (``stagegym.baselines``).

Their contract (:class:`~stagegym.contracts.Agent`, :class:`~stagegym.contracts.Policy`,
:class:`~stagegym.contracts.Budget`) lives in :mod:`stagegym.contracts`.
"""
