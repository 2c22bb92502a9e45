"""Demonstrations on disk: record (:func:`collect`), store and read (:func:`load`), instruction images.

One HDF5 format for every dataset (see :mod:`stagegym.data.dataset`): expert episodes and negatives
(mistake modes, random actions), each step's camera image, depth, state, action and ground-truth
labels (stage, terminal, stage events), with the env id, kwargs, camera and image size at the root so
that a dataset made for another task or resolution is refused with a clear error.
"""

from stagegym.data.collect import CollectStats, collect, negative_plan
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
    load,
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
    "collect",
    "instruction_images",
    "load",
    "negative_plan",
]
