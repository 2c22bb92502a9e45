"""Teleop-replay imitation ("Repeatable Folding Task by Humanoid Robot Worker Using Deep Learning", Sec. III-IV),
plugin and agent ``teleop-replay``.

A deep convolutional autoencoder (DCAE) compresses each head-camera frame to a few image features; a
time-delay network (TDNN) over a sliding window of ``[image features, 14 motor signals]`` predicts the next
motor command (online generation, the last executed motion copied forward); the executed command blends
an outside signal with the prediction, ``exe = P * outside + (1 - P) * predicted`` (eq. 1). As a reward it
scores agreement with the predicted motion and features, plus potential-based progress along the
demonstrations. It reads observations only (frames and the state's motor signals), never ground-truth info.

By job: :mod:`.config` (settings), :mod:`.nets` (DCAE, TDNN), :mod:`.train` (fitting), :mod:`.model`
(:class:`TeleopModel`, the stateless reward model and online generation), :mod:`.files` (safe model
files), :mod:`.replay` (the wrapper, the policy, the plugin), :mod:`.agent` (the bench agent).
"""

from stagegym.wrappers.teleop.config import MODEL_FORMAT, MODEL_VERSION, TeleopConfig
from stagegym.wrappers.teleop.model import TeleopModel
from stagegym.wrappers.teleop.replay import TeleopPolicy, TeleopReplay, blend, command_action, make_teleop_replay, plugin

__all__ = [
    "MODEL_FORMAT",
    "MODEL_VERSION",
    "TeleopConfig",
    "TeleopModel",
    "TeleopPolicy",
    "TeleopReplay",
    "blend",
    "command_action",
    "make_teleop_replay",
    "plugin",
]
