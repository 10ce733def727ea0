"""The paper's learning-rate shape: linear warm-up, then step-down at fractions of the epochs."""

from __future__ import annotations

import math


def lr_factor(step: int, steps_per_epoch: int, epochs: int, milestones, gamma: float,
              warmup_steps: int, warmup_ratio: float, final: tuple[int, float] | None = None) -> float:
    """Multiplier of the base lr at optimiser step ``step`` (0-based).

    Milestones are fractions of ``epochs``: with 6 epochs, [0.5, 0.8333] steps down after epochs
    3 and 5 (epochs 1-3 at lr, 4-5 at lr*gamma, 6 at lr*gamma^2), as in docs/recipe.md §3.3. ``final`` =
    (n, factor): the last n epochs run at ``factor`` instead (``augment.lr`` for the noisy epochs).
    """
    epoch = step // max(1, steps_per_epoch)
    if final is not None and epoch >= epochs - final[0]:
        return final[1]
    drops = sum(epoch >= math.floor(m * epochs + 1e-6) for m in milestones)
    factor = gamma**drops
    if warmup_steps > 0 and step < warmup_steps:
        factor *= warmup_ratio + (1.0 - warmup_ratio) * step / warmup_steps
    return factor
