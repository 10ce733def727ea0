"""Corruptions: pure, seeded ``Sample -> Sample`` functions; nothing else in the code corrupts data.

Every draw comes from ``fusionlab.seeding.rng_for(sample.key, purpose)``, so results do not
depend on process, worker, order or fusion step. See docs/corruptions.md for the exact math.
"""

from .config import (
    Augmentation,
    Corruption,
    MisalignSpec,
    build_augment,
    build_corruption,
    validate_augment,
    validate_corruption,
)
from .lidar import (
    BEAM_TABLES,
    HDL32E_ELEVATIONS,
    BeamTable,
    hdl32e_window,
    reduce_points,
    remove_beams,
)
from .misalignment import apply_misalignment, draw_misalignment, misalign, rotation_xyz
from .summary import summarize_applied

__all__ = [
    "Augmentation", "Corruption", "MisalignSpec", "build_augment", "build_corruption",
    "validate_augment", "validate_corruption", "BEAM_TABLES", "HDL32E_ELEVATIONS", "BeamTable",
    "hdl32e_window", "reduce_points", "remove_beams", "apply_misalignment", "draw_misalignment", "misalign",
    "rotation_xyz", "summarize_applied",
]
