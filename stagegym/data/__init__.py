"""Demonstrations: record to disk (:func:`collect`) or in memory (:func:`record_rollouts`), store and
read (:func:`load`), instruction images.

One HDF5 format for every dataset (see :mod:`stagegym.data.dataset`): expert episodes and negatives
(mistake modes, random actions), each step's camera image, depth, state, action and ground-truth
labels (stage, terminal, stage events), with the env id, kwargs, camera and image size at the root so
that a dataset made for another task or resolution is refused with a clear error.
"""

from stagegym.data.collect import CollectStats, collect, negative_plan, record_rollouts
from stagegym.data.dataset import (
    FORMAT,
    FORMAT_VERSION,
    Dataset,
    DatasetError,
    DatasetMeta,
    DatasetMismatchError,
    DatasetWriter,
    Episode,
    Frames,
    Transitions,
    check_state_layout,
    load,
    read_seed_ranges,
    seed_ranges,
)
from stagegym.data.instructions import InstructionSet, instruction_images

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "CollectStats",
    "Dataset",
    "DatasetError",
    "DatasetMeta",
    "DatasetMismatchError",
    "DatasetWriter",
    "Episode",
    "Frames",
    "InstructionSet",
    "Transitions",
    "check_state_layout",
    "collect",
    "instruction_images",
    "read_seed_ranges",
    "seed_ranges",
    "load",
    "negative_plan",
    "record_rollouts",
]
