"""BODA: the Siamese Behavior-Outcome Dual Assessment reward (Chang et al., "Automated Action Evaluation for
Robotic Imitation Learning via Siamese Neural Networks", Sec. III-B/C), plugins ``boda``, ``boda-A``,
``boda-B``.

While working on stage ``s`` the reward comes from the stage classifier ``C_s`` (one CNN, a sigmoid head
per stage). Once ``C_s`` reaches the threshold ``alpha`` BODA judges the stage end:

* the **action module** (Siamese network I): one CNN embeds the observation and the stage's instruction
  images (the demonstrations' stage-end frames, extracted at several time spans); it says *match* when
  the observation lies within a calibrated distance of the nearest instruction image of the stage;
* the **environment-change module** (Siamese network II): a change encoder (``N_I`` and ``N_O`` are one
  network with shared weights) embeds the change between a stage's start and end images, instruction
  pair and observed pair alike, and a comparator says whether the two changes are the same.

A stage passes only when both say yes (``boda``); ``boda-A`` asks the action module alone, ``boda-B`` the
environment-change module alone (the paper's Table II). On a pass the stage machine moves to the next
stage; on a fail ``info["boda"] == "fail"`` and the target switches to ``C_{s-1}`` until the scene looks
like the start of stage ``s`` again (:mod:`.machine`). The machine is the reward state, so CEM plans with
it from copies of the live state.

**Workspace crop, not a segmentation mask.** The environment-change module reads the rows below the back
wall (``crop_top``), where the objects and targets are. A mask of the robot from the simulator's
segmentation render would need the simulator at scoring time: the reward would stop being a function of
the observation (a planner scores observations, and a real camera has no segmentation). The crop keeps
it observation-only; the arm, where it reaches over the desk, stays in the crop, and the module learns
to look past it from pairs whose arm poses differ.

**What it learns from.** Expert demonstrations (stage ends, and half-way frames as negatives), the
experts' mistake modes and random-action episodes. Each mistake mode has a role
(:data:`~.config.MISTAKE_ROLES`): a right action without the outcome (Tetris ``slip``, Push ``short``) is
a match for the action module and a mismatch for the change module, an outcome reached the wrong way
(Push ``knock``) the other way round, so each module learns its own half of the judgement. The stage
classifiers learn from experts and random episodes only (the mistakes are BODA's to catch).

**Two options that read the arm's state** (off by default: the paper's modules read images). ``grip``: the
environment-change module also reads the gripper's state terms at the stage's start and end (on the ABB
tasks the jaw opening and the jaw target relative to it), so what the hand holds is part of the outcome.
``proprio``: the stage classifiers also read the arm's own state terms. Both need ``obs_mode="pixels+state"``.

It reads observations only (``pixels``, and ``state`` with those options), never the env's ground-truth
info. Files are zips of JSON and
safetensors (:mod:`.files`). By job: :mod:`.config`, :mod:`.nets` (torch networks), :mod:`.samples`
(stage-end queries), :mod:`.modules` (fitting and judging), :mod:`.machine`, :mod:`.model`
(:class:`BODAReward`), :mod:`.files`, :mod:`.plugin`, :mod:`.evaluate` (judgement quality).
"""

from stagegym.wrappers.boda.config import MISTAKE_ROLES, MODEL_FORMAT, MODEL_VERSION, VARIANTS, BODAConfig
from stagegym.wrappers.boda.model import BODAReward
from stagegym.wrappers.boda.plugin import BODAWrapper, make_boda, make_boda_a, make_boda_b, plugin, plugin_a, plugin_b

__all__ = [
    "MISTAKE_ROLES",
    "MODEL_FORMAT",
    "MODEL_VERSION",
    "VARIANTS",
    "BODAConfig",
    "BODAReward",
    "BODAWrapper",
    "make_boda",
    "make_boda_a",
    "make_boda_b",
    "plugin",
    "plugin_a",
    "plugin_b",
]
