"""The LightningDataModule: cached samples -> (augmentation, noise | corruption) -> resize -> collate."""

from __future__ import annotations

import functools
import os
from collections.abc import Callable

import lightning.pytorch as pl
import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from ..utils import die_with_parent
from .batch import collate
from .cache import SampleCache
from .sample import Sample
from .transforms import GlobalAugmentation, resize_images

Transform = Callable[[Sample], Sample]


class SampleDataset(Dataset):
    """Samples of one split. ``transform`` is a corruption (validation); ``augmentation`` (the global
    BEV transform) and ``noise`` (the last-epoch misalignment) are for training samples.

    ``noise_on`` and ``epoch`` are plain attributes: DataLoader workers are not persistent, so the
    values set before an epoch's iterator is created reach the workers of that epoch.
    """

    def __init__(self, cache: SampleCache, keys: list[str], image_size, transform: Transform | None = None,
                 noise: Transform | None = None, augmentation: GlobalAugmentation | None = None):
        self.cache, self.keys, self.image_size = cache, list(keys), tuple(image_size)
        self.transform, self.noise, self.noise_on = transform, noise, False
        self.augmentation, self.epoch = augmentation, 0

    def __len__(self) -> int:
        return len(self.keys)

    def __getitem__(self, i: int) -> Sample:
        sample = self.cache.get(self.keys[i])
        if self.augmentation is not None:
            sample = self.augmentation(sample, self.epoch)
        if self.noise_on and self.noise is not None:
            sample = self.noise(sample)
        if self.transform is not None:
            sample = self.transform(sample)
        return resize_images(sample, self.image_size)


def _init_worker(worker_id: int, parent_pid: int) -> None:
    """Per-sample draws never use global RNG; the seeding only keeps stray library randomness
    reproducible. The worker dies with the training process (:func:`die_with_parent`)."""
    die_with_parent(parent_pid)
    seed = torch.initial_seed() % 2**32
    np.random.seed(seed)


class FusionDataModule(pl.LightningDataModule):
    """Train and val loaders over one reader's cached samples; shuffling seeded by ``seed``."""

    def __init__(self, cache: SampleCache, train_keys: list[str], val_keys: list[str], image_size,
                 batch_size: int, num_workers: int = 0, seed: int = 0,
                 corruption: Transform | None = None, train_noise: Transform | None = None,
                 augmentation: GlobalAugmentation | None = None):
        super().__init__()
        self.train_set = SampleDataset(cache, train_keys, image_size, noise=train_noise,
                                       augmentation=augmentation)
        self.val_set = SampleDataset(cache, val_keys, image_size, transform=corruption)
        self.batch_size, self.num_workers, self.seed = batch_size, num_workers, seed
        self.train_generator: torch.Generator | None = None
        self._resume_generator: torch.Tensor | None = None

    def resume_shuffling(self, state: torch.Tensor) -> None:
        """Start the training shuffles where an interrupted fit's had reached (the generator's
        state its last-epoch checkpoint kept), so a resumed fit draws the epochs it would have."""
        self._resume_generator = state

    def set_train_noise(self, on: bool) -> None:
        self.train_set.noise_on = bool(on)

    def set_train_epoch(self, epoch: int) -> None:
        """The epoch whose augmentation draws the next training iterator makes."""
        self.train_set.epoch = int(epoch)

    def _loader(self, ds: Dataset, shuffle: bool) -> DataLoader:
        gen = torch.Generator().manual_seed(self.seed)
        return DataLoader(
            ds, batch_size=self.batch_size, shuffle=shuffle, num_workers=self.num_workers,
            collate_fn=collate, generator=gen,
            worker_init_fn=functools.partial(_init_worker, parent_pid=os.getpid()),
            persistent_workers=False, drop_last=False,
        )

    def train_dataloader(self) -> DataLoader:
        loader = self._loader(self.train_set, shuffle=True)
        if self._resume_generator is not None:
            loader.generator.set_state(self._resume_generator)
        self.train_generator = loader.generator
        return loader

    def val_dataloader(self) -> DataLoader:
        return self._loader(self.val_set, shuffle=False)
