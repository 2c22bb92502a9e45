"""How the bench finds and builds agents: through the ``stagegym.agents`` entry points only.

Every agent, built-in or third-party, is an :class:`~stagegym.contracts.Agent` subclass named by an
entry point (``stagegym bench --agent NAME``) or directly as ``"package.module:Class"``; its ``cost``
and ``doc`` are class attributes. Classes are imported only when a grid asks for them, so a grid
without PPO never imports torch, and an agent whose module does not import is a
:class:`~stagegym.plugins.PluginError` saying how to fix it (or, for the quick grid, a skip).
"""

from __future__ import annotations

import dataclasses
import typing
from dataclasses import dataclass
from typing import Any

from stagegym import plugins
from stagegym.contracts import Agent
from stagegym.plugins import PluginError


def load_agent_class(name: str) -> type[Agent]:
    """The agent class registered as ``name`` (or named ``module:Class``).

    Raises :class:`PluginError` for an unknown name or one that does not import, and :class:`TypeError`
    for an entry point that names something other than an Agent subclass.
    """
    cls = plugins.load("agents", name)
    if not (isinstance(cls, type) and issubclass(cls, Agent)):
        raise TypeError(
            f"agent {name!r} names {cls!r}, not a subclass of stagegym.contracts.Agent; point the entry point "
            "(or 'module:Class') at the agent class."
        )
    return cls


def agent_available(name: str) -> tuple[bool, str]:
    """``(True, "")`` if the agent's class imports, else ``(False, why)``: the quick grid's skip notes."""
    try:
        load_agent_class(name)
    except (PluginError, TypeError) as exc:
        return False, str(exc)
    return True, ""


@dataclass(frozen=True)
class AgentListing:
    """One row of ``stagegym bench --list-agents``."""

    name: str
    target: str
    cost: int | None
    doc: str
    error: str = ""

    @property
    def imports(self) -> bool:
        return not self.error


def list_agents() -> list[AgentListing]:
    """Every registered agent with its class's ``cost`` and ``doc``; this imports each one, to say
    whether it works here (an agent that does not import is listed with the reason)."""
    rows = []
    for name, ep in plugins.available("agents").items():
        try:
            cls = load_agent_class(name)
        except (PluginError, TypeError) as exc:
            rows.append(AgentListing(name, ep.value, None, "", str(exc)))
            continue
        rows.append(AgentListing(name, ep.value, int(cls.cost), cls.doc or (cls.__doc__ or "").strip().split("\n")[0]))
    return rows


def _coerce(hint: Any, value: Any) -> Any:
    """A TOML table (dict) for a parameter typed as a dataclass (or ``Dataclass | None``) becomes
    that dataclass, recursively, so grid files can set e.g. ``[agent_kwargs.cem-sim.config]``."""
    if not isinstance(value, dict):
        return value
    candidates = [hint, *typing.get_args(hint)]
    for cand in candidates:
        if isinstance(cand, type) and dataclasses.is_dataclass(cand):
            try:
                hints = typing.get_type_hints(cand)
            except Exception:  # noqa: BLE001 - unresolvable annotations: pass the fields through
                hints = {}
            return cand(**{k: _coerce(hints.get(k), v) for k, v in value.items()})
    return value


def _coerce_kwargs(cls: type, kwargs: dict[str, Any]) -> dict[str, Any]:
    try:
        hints = typing.get_type_hints(cls.__init__)
    except Exception:  # noqa: BLE001 - unresolvable annotations: pass the kwargs through
        return kwargs
    return {k: _coerce(hints.get(k), v) for k, v in kwargs.items()}


def make_agent(name: str, **kwargs: Any) -> Agent:
    """Instantiate an agent with the grid's ``agent_kwargs`` (dicts for dataclass-typed parameters are
    turned into those dataclasses)."""
    cls = load_agent_class(name)
    coerced = _coerce_kwargs(cls, kwargs)
    try:
        return cls(**coerced)
    except TypeError as exc:
        raise TypeError(
            f"agent {name!r} ({cls.__module__}:{cls.__qualname__}) rejected kwargs {sorted(coerced)}: {exc}. "
            "Fix [agent_kwargs] in the grid file."
        ) from exc


__all__ = ["AgentListing", "agent_available", "list_agents", "load_agent_class", "make_agent"]
