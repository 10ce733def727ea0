"""Temporal misalignment (MultiCorrupt): a sensor delivers the previous keyframe's data as if it
were current. The reader serves the previous keyframe (``previous_key``); the job's sample cache
hands it to the corruption (``Corruption.with_frames``)."""

from __future__ import annotations

import dataclasses

import numpy as np

from ..data.sample import Sample
from ..seeding import rng_for
from .family import family, probability


@family(("lidar", "camera"), needs_previous=True, p=probability)
def temporal_misalignment(sample: Sample, p: float, previous: Sample | None) -> Sample:
    """With probability ``p`` the LiDAR frame (keyframe and every sweep, as recorded then, in
    the sensor frames of then) and, independently, each camera's image come from ``previous``,
    the keyframe 0.5 s earlier. Calibration and ground truth stay the current ones. Without a
    previous keyframe (a scene's first sample) the data is unchanged and ``has_previous`` is 0.
    """
    draws = rng_for(sample.key, "temporal_misalignment").random(1 + sample.num_cameras) < p
    lidar, cams = bool(draws[0]), np.nonzero(draws[1:])[0]
    record = {"p": float(p), "has_previous": int(previous is not None), "lidar_replaced": 0,
              "cameras_replaced": [], "frames_replaced": 0}
    if previous is None:
        return dataclasses.replace(sample, applied={**sample.applied, "temporal_misalignment": record})
    if previous.images.shape != sample.images.shape:
        raise ValueError(f"temporal_misalignment: previous keyframe of {sample.key!r} has images "
                         f"{previous.images.shape}, the sample {sample.images.shape}")
    images, depth = sample.images, sample.depth
    if len(cams):
        images = sample.images.copy()
        images[cams] = previous.images[cams]
        if depth is not None and previous.depth is not None:  # the depth of what is shown
            depth = depth.copy()
            depth[cams] = previous.depth[cams]
    sweeps = previous.sweeps if lidar else sample.sweeps
    record.update(lidar_replaced=int(lidar), cameras_replaced=cams.tolist(),
                  frames_replaced=int(lidar) + len(cams),
                  n_in=sum(len(s.points) for s in sample.sweeps),
                  n_out=sum(len(s.points) for s in sweeps))
    return dataclasses.replace(sample, sweeps=sweeps, images=images, depth=depth,
                               applied={**sample.applied, "temporal_misalignment": record})
