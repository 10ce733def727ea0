"""Sensor constants shared by the data (synthetic LiDAR) and the corruptions (beam removal)."""

from __future__ import annotations

import numpy as np

# docs/recipe.md §4.2, the nuScenes HDL-32E as binned by the authors' (= MIT BEVFusion's) code: 32 nominal
# beam elevations in radians counted from the top: b[0] = 0.1862, b[k] = b[k-1] - 0.023275,
# b[31] set explicitly to -0.5353. Beam k (k >= 1) holds b[k] - m < theta < b[k-1] - m, m = 0.012.
HDL32E_ELEVATIONS = np.empty(32)
HDL32E_ELEVATIONS[0] = 0.1862
for _k in range(1, 31):
    HDL32E_ELEVATIONS[_k] = HDL32E_ELEVATIONS[_k - 1] - 0.023275
HDL32E_ELEVATIONS[31] = -0.5353
HDL32E_MARGIN = 0.012
