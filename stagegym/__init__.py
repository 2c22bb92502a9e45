"""stagegym: multi-stage robot tasks on MuJoCo with ground-truth stage progress, for learning rewards from demonstrations.

``import stagegym`` registers every environment with Gymnasium (``stagegym/<Task>-v0``).
"""

from stagegym._gl import choose_backend as _choose_backend

_choose_backend()  # must run before mujoco is imported anywhere

from stagegym.envs.registry import env_ids, register_all, resolve_env_id  # noqa: E402

__version__ = "0.1.0"

register_all()

__all__ = ["__version__", "env_ids", "resolve_env_id"]
