"""The embedded synthetic dataset: procedural driving scenes with a spinning LiDAR and cameras.

One scene per sample key, rebuilt bit for bit from ``rng_for(key, "synthesis.*")``. The world
is built so that both sensors matter: far and small objects get few LiDAR points but stay
visible in the images, box-shaped look-alikes resemble objects to the LiDAR but not to the
camera, and only the LiDAR measures depth directly.

Geometry, all in the keyframe LiDAR frame (x forward, y left, z up; sensor at the origin, ground
at ``z = -lidar_height``): labelled objects are unions of oriented boxes / vertical cylinders
("parts") sharing one owner id, distractors (buildings, walls, poles, trunks, look-alikes) are
unlabelled owners. Both sensors ray-cast the same primitives, so a LiDAR return on an object
projects onto that object's pixels. ``Boxes.num_pts`` counts the returns of the keyframe AND of
every sweep that hit the object.

Modules, in the order a sample is made:
- ``params``: ``WorldParams``, every value that determines a sample, checked on construction;
- ``parts``: class sizes and colours, and the ``Part``s each kind of object is made of;
- ``scene``: the ``Scene`` and ``Road`` records and the builder that places owners without overlap;
- ``layout``: ``build_scene``, the named builders of road, buildings, vehicles, people, look-alikes;
- ``surfaces``: ground materials and object patterns (colour and LiDAR reflectivity);
- ``raycast``: nearest hits of many rays against boxes, cylinders and the ground;
- ``lidar``: the beam table (docs/recipe.md §4.2) and one sweep of the spinning LiDAR;
- ``camera``: the rig's calibration and the renderer;
- ``reader``: ``SyntheticReader`` (the Reader protocol) and ``render_sample``.
"""

from .camera import camera_calibration
from .lidar import RING_BIN_HI, RING_BIN_LO, RING_ELEVATION
from .params import CLASSES, WorldParams
from .raycast import GROUND, SKY
from .reader import GENERATOR_VERSION, Render, SyntheticReader

__all__ = [
    "CLASSES",
    "GENERATOR_VERSION",
    "GROUND",
    "RING_BIN_HI",
    "RING_BIN_LO",
    "RING_ELEVATION",
    "Render",
    "SKY",
    "SyntheticReader",
    "WorldParams",
    "camera_calibration",
]
