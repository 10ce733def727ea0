"""Corruptions: pure, seeded ``Sample -> Sample`` functions; nothing else in the code corrupts data.

Every draw comes from ``fusionlab.seeding.rng_for(sample.key, purpose)``, so results do not
depend on process, worker, order or fusion step. See docs/corruptions.md for the exact math.
"""

from .camera import brightness, dark, missing_camera, motion_blur
from .config import (
    Augmentation,
    Corruption,
    MisalignSpec,
    build_augment,
    build_corruption,
    validate_augment,
    validate_corruption,
)
from .family import SEVERITIES, Effect, FamilyInfo, family
from .lidar import (
    BEAM_TABLES,
    HDL32E_ELEVATIONS,
    BeamTable,
    beams_reducing,
    crosstalk,
    fov_loss,
    hdl32e_window,
    object_failure,
    points_reducing,
    reduce_points,
    remove_beams,
)
from .misalignment import (
    apply_misalignment,
    draw_misalignment,
    misalign,
    rotation_xyz,
    spatial_misalignment,
)
from .summary import summarize_applied
from .temporal import temporal_misalignment
from .weather import fog, snow

__all__ = [
    "Augmentation", "Corruption", "MisalignSpec", "build_augment", "build_corruption",
    "validate_augment", "validate_corruption", "BEAM_TABLES", "HDL32E_ELEVATIONS", "BeamTable",
    "hdl32e_window", "reduce_points", "remove_beams", "apply_misalignment", "draw_misalignment", "misalign",
    "rotation_xyz", "summarize_applied", "SEVERITIES", "Effect", "FamilyInfo", "family",
    "beams_reducing", "points_reducing", "fog", "snow", "motion_blur", "brightness", "dark",
    "missing_camera", "temporal_misalignment", "spatial_misalignment", "crosstalk", "fov_loss",
    "object_failure",
]
