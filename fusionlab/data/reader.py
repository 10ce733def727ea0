"""What every dataset reader provides: keys per split and one ``Sample`` per key."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from .sample import Sample


@runtime_checkable
class Reader(Protocol):
    """A dataset: synthetic scenes, nuScenes or KITTI. Readers are picklable (DataLoader workers)."""

    classes: list[str]

    def keys(self, split: str) -> list[str]:
        """Stable sample keys of a split ('train' or 'val'), in a fixed order."""
        ...

    def load(self, key: str) -> Sample:
        """The clean sample for a key; raises a clear error naming the key or file when it cannot."""
        ...

    def fingerprint(self) -> str:
        """A short hash of everything that determines the samples (for the on-disk cache)."""
        ...
