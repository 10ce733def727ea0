"""Deterministic random generators per sample: every draw about a sample comes from here.

A generator is seeded by a hash of the sample key and a purpose tag, never by global state,
process, worker id, order or model, so every fusion step sees exactly the same draws.
"""

from __future__ import annotations

import hashlib

import numpy as np


def seed_for(key: str, purpose: str, extra: int = 0) -> int:
    """A stable 64-bit seed from a sample key, a purpose tag and an optional integer (e.g. seed)."""
    digest = hashlib.sha256(f"{purpose}\0{key}\0{extra}".encode()).digest()
    return int.from_bytes(digest[:8], "little")


def rng_for(key: str, purpose: str, extra: int = 0) -> np.random.Generator:
    """A numpy Generator for one purpose ('synthesis', 'misalign', 'points', ...) about one sample."""
    return np.random.default_rng(seed_for(key, purpose, extra))
