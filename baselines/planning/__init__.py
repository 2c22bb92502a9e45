"""Planners: the CEM search, BODA's stage-wise loop, MPC on the simulator, and MPC in a learned latent model.

* :mod:`.config` — :class:`CEMConfig`, :class:`StageLoopConfig`
* :mod:`.search` — :func:`cem_search` over open-loop action sequences
* :mod:`.stage_loop` — :class:`StageLoop`, stage classifiers and judges (the oracle ones)
* :mod:`.sim` — :class:`CEMPlanner` / :class:`CEMAgent` (``cem-sim``): the simulator as the model
* :mod:`.latent_model` — BODA's latent variable model, its ELBO, files and training
* :mod:`.latent` — MPC-CEM in that latent space: :class:`LatentCEMPlanner`, :class:`LatentCEMAgent` (``cem-latent``)
"""

from stagegym.baselines.planning.config import CEMConfig, StageLoopConfig
from stagegym.baselines.planning.search import SearchResult, cem_search, sample_sequences, to_actions
from stagegym.baselines.planning.sim import UNSTABLE_SCORE, CEMAgent, CEMBCAgent, CEMPlanner, PlanResult, default_hold_dims, make_scratch_env
from stagegym.baselines.planning.stage_loop import (
    Judge,
    OracleStageReward,
    StageEvent,
    StageLoop,
    StageReward,
    oracle_judge,
    oracle_stage_reward,
)

__all__ = [
    "UNSTABLE_SCORE",
    "CEMAgent",
    "CEMBCAgent",
    "CEMConfig",
    "CEMPlanner",
    "Judge",
    "OracleStageReward",
    "PlanResult",
    "SearchResult",
    "StageEvent",
    "StageLoop",
    "StageLoopConfig",
    "StageReward",
    "cem_search",
    "default_hold_dims",
    "make_scratch_env",
    "oracle_judge",
    "oracle_stage_reward",
    "sample_sequences",
    "to_actions",
]
