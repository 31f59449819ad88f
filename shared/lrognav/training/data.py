"""Torch views of a training cache: examples as tensors, a resumable epoch order, batching.

Consumes a :class:`~lrognav.learning.cache.TrainingCache` (anything with ``len()``, ``.spec``
and ``example(i, rng)``); produces dicts of tensors keyed by the network's input names
(:data:`~lrognav.inference.inputs.INPUT_NAMES`) and ``labels/<name>`` for the targets.

Determinism. Example ``i`` of epoch ``e`` draws its target and room belief from
``numpy.random.default_rng([seed, e, i])``, so what a step sees depends only on the seed and the
step, not on the number of loader workers or on where a run was resumed. Validation uses a fixed
epoch (:data:`VAL_EPOCH`) and fixed indices, so successive evaluations are comparable.
"""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np
import torch
from torch.utils.data import Dataset, DistributedSampler

from lrognav.inference.inputs import INPUT_NAMES

LABEL_NAMES: tuple[str, ...] = ("object", "area", "o2r", "support", "loss_mask", "o2r_support")
LABEL_PREFIX = "labels/"
VAL_EPOCH = 2**31 - 1  # the rng stream of validation examples, apart from any training epoch


class CacheDataset(Dataset):
    """Example ``indices[k]`` of ``cache`` as a dict of tensors (inputs and ``labels/...``).

    :meth:`set_epoch` picks the epoch whose rng stream the examples draw from."""

    def __init__(self, cache, seed: int, indices: list[int] | None = None) -> None:
        self.cache = cache
        self.seed = int(seed)
        self.indices = list(range(len(cache))) if indices is None else [int(i) for i in indices]
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return len(self.indices)

    def __getitem__(self, k: int) -> dict[str, torch.Tensor]:
        i = self.indices[k]
        rng = np.random.default_rng([self.seed, self.epoch, i])
        inputs, labels = self.cache.example(i, rng)
        item = {name: _tensor(getattr(inputs, name)) for name in INPUT_NAMES}
        for name in LABEL_NAMES:
            item[LABEL_PREFIX + name] = _tensor(getattr(labels, name))
        return item


def _tensor(value: np.ndarray) -> torch.Tensor:
    """A tensor of the array's shape (0-d stays 0-d), copied when not contiguous or read-only."""
    arr = np.asarray(value)
    if not (arr.flags.c_contiguous and arr.flags.writeable):
        arr = arr.copy()
    return torch.from_numpy(arr)


def split_batch(batch: dict[str, torch.Tensor], device: torch.device) -> tuple[dict, dict]:
    """A collated batch -> (inputs, labels) on ``device``."""
    inputs = {n: batch[n].to(device, non_blocking=True) for n in INPUT_NAMES}
    labels = {n: batch[LABEL_PREFIX + n].to(device, non_blocking=True) for n in LABEL_NAMES}
    return inputs, labels


class ResumableSampler(DistributedSampler):
    """:class:`DistributedSampler` (shuffled per epoch from ``seed``, one slice per rank, the
    last partial batch dropped) that can start part-way through an epoch: ``start_batch``
    batches of this rank are skipped, so a resumed run sees exactly the batches it had left."""

    def __init__(
        self,
        dataset: Dataset,
        batch_size: int,
        seed: int,
        num_replicas: int = 1,
        rank: int = 0,
        shuffle: bool = True,
    ) -> None:
        super().__init__(
            dataset,
            num_replicas=num_replicas,
            rank=rank,
            shuffle=shuffle,
            seed=seed,
            drop_last=True,
        )
        self.batch_size = int(batch_size)
        self.start_batch = 0

    @property
    def batches_per_epoch(self) -> int:
        return self.num_samples // self.batch_size

    def __iter__(self) -> Iterator[int]:
        indices = list(super().__iter__())
        usable = self.batches_per_epoch * self.batch_size
        return iter(indices[self.start_batch * self.batch_size : usable])

    def __len__(self) -> int:
        return max(0, (self.batches_per_epoch - self.start_batch) * self.batch_size)


def val_indices(n_examples: int, n_val: int) -> list[int]:
    """``n_val`` indices spread evenly over the cache (all of them when it is smaller)."""
    if n_val <= 0 or n_val >= n_examples:
        return list(range(n_examples))
    return sorted({int(math.floor(k * n_examples / n_val)) for k in range(n_val)})
