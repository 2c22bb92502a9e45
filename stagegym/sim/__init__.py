"""MuJoCo plumbing shared by every environment: assets, rendering, state."""

from stagegym.sim.assets import asset_path, load_spec
from stagegym.sim.render import CameraRenderer
from stagegym.sim.state import get_physics_state, physics_state_size, set_physics_state

__all__ = [
    "CameraRenderer",
    "asset_path",
    "get_physics_state",
    "load_spec",
    "physics_state_size",
    "set_physics_state",
]
