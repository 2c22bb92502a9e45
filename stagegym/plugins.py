"""One plugin mechanism: entry-point groups for envs, rewards, agents and features.

The built-ins are declared in stagegym's own ``pyproject.toml`` exactly as a third party declares
theirs, e.g.::

    [project.entry-points."stagegym.rewards"]
    my-reward = "my_package.rewards:plugin"        # a stagegym.contracts.RewardPlugin

    [project.entry-points."stagegym.agents"]
    my-agent = "my_package.agents:MyAgent"         # a stagegym.contracts.Agent subclass

so ``stagegym bench --reward my-reward --agent my-agent`` resolves theirs like ours. Entry points are
loaded only when asked for: listing them imports nothing heavy (torch, SB3).
"""

from __future__ import annotations

import importlib
from importlib.metadata import EntryPoint, entry_points
from typing import Any, Literal

Kind = Literal["envs", "rewards", "agents", "features"]
GROUPS: dict[str, str] = {
    "envs": "stagegym.envs",
    "rewards": "stagegym.rewards",
    "agents": "stagegym.agents",
    "features": "stagegym.features",
}
_WHAT = {"envs": "env", "rewards": "reward", "agents": "agent", "features": "feature"}


class PluginError(ImportError):
    """A plugin that is unknown or does not import; the message says which and how to fix it."""


def _group(kind: str) -> str:
    if kind not in GROUPS:
        raise ValueError(f"unknown plugin kind {kind!r}; one of {sorted(GROUPS)}.")
    return GROUPS[kind]


def available(kind: Kind) -> dict[str, EntryPoint]:
    """Every registered plugin of ``kind``, by name, not yet loaded (in declaration order)."""
    return {ep.name: ep for ep in entry_points(group=_group(kind))}


def load(kind: Kind, name: str) -> Any:
    """The object the entry point ``name`` of ``kind`` names; ``"package.module:attr"`` works too.

    Raises :class:`PluginError` for an unknown name (listing the known ones) or one that does not import.
    """
    what = _WHAT[kind]
    plugins = available(kind)
    if name in plugins:
        target = plugins[name].value
    elif ":" in name:
        target = name
    else:
        raise PluginError(
            f"unknown {what} {name!r}; registered: {', '.join(plugins) or '(none)'}. Register one in the "
            f"'{_group(kind)}' entry-point group of your package, or name it directly as 'package.module:attr' "
            "(reinstall stagegym if a built-in is missing)."
        )
    module_name, _, attr = target.partition(":")
    try:
        obj: Any = importlib.import_module(module_name.strip())
    except ImportError as exc:
        raise PluginError(
            f"{what} {name!r} needs module {module_name}, which does not import ({type(exc).__name__}: {exc}). "
            "Install what it needs (e.g. pip install -e '.[rl]' for the SB3 agents, '.[rewards]' for learned rewards)."
        ) from exc
    try:
        for part in attr.strip().split("."):
            obj = getattr(obj, part)
    except AttributeError:
        raise PluginError(f"{what} {name!r}: module {module_name} has no {attr!r} (entry point {target}).") from None
    return obj


__all__ = ["GROUPS", "PluginError", "available", "load"]
