"""The ABB YuMi single-arm desk tasks of the BODA paper: Tetris, Kit Assembly, Push a Ball."""

from stagegym.envs.abb.kit_assembly import KitAssemblyEnv
from stagegym.envs.abb.push_ball import PushBallEnv
from stagegym.envs.abb.tetris import TetrisEnv

__all__ = ["KitAssemblyEnv", "PushBallEnv", "TetrisEnv"]
