"""What each kind of object is made of: class sizes, colours and the parts (boxes, cylinders).

A labelled object is a union of parts sharing one owner; each part is given in its owner's box
frame, so the same parts serve any position and heading.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

# Part shapes: oriented boxes and vertical capped cylinders (half sizes (r, r, h/2)).
BOX, CYLINDER = 0, 1


class Pattern:
    """Surface patterns the camera paints on a part (stored per primitive as ints)."""

    PLAIN, BODY, GLASS, CAB, CONE, STRIPES, FOLIAGE, FACADE, BARK, CARGO, HEAD = range(11)


class Part(NamedTuple):
    """One box or cylinder of an object, in the owner's box frame (z relative to the box centre)."""

    offset: tuple  # (x, y, z) of the part's centre from the owner's box centre
    half: tuple  # half extents (l/2, w/2, h/2); cylinders (r, r, h/2)
    shape: int  # BOX or CYLINDER
    pattern: int  # a Pattern
    color: np.ndarray  # base colour, RGB in [0, 1]
    second_color: np.ndarray  # stripes, glass, windows, hair
    reflectivity: float  # LiDAR reflectivity


# A person's face is skin, the rest of the head hair.
HAIR = np.array([0.12, 0.08, 0.05])

CAR_COLOURS = np.array(
    [
        [0.86, 0.86, 0.86],
        [0.07, 0.07, 0.08],
        [0.60, 0.62, 0.65],
        [0.34, 0.35, 0.37],
        [0.62, 0.08, 0.07],
        [0.10, 0.20, 0.52],
        [0.05, 0.08, 0.22],
        [0.70, 0.62, 0.46],
        [0.88, 0.70, 0.10],
    ]
)
TRUCK_COLOURS = np.array(
    [
        [0.90, 0.90, 0.88],
        [0.85, 0.42, 0.08],
        [0.12, 0.25, 0.60],
        [0.65, 0.10, 0.08],
        [0.50, 0.50, 0.52],
    ]
)
SHIRT_COLOURS = np.array(
    [
        [0.75, 0.10, 0.10],
        [0.15, 0.25, 0.65],
        [0.90, 0.90, 0.88],
        [0.08, 0.08, 0.08],
        [0.92, 0.80, 0.15],
        [0.50, 0.50, 0.50],
        [0.45, 0.28, 0.15],
        [0.90, 0.55, 0.65],
    ]
)
PANTS_COLOURS = np.array(
    [[0.10, 0.12, 0.25], [0.06, 0.06, 0.06], [0.35, 0.35, 0.37], [0.60, 0.52, 0.38]]
)
SKIN_COLOURS = np.array(
    [[0.93, 0.76, 0.62], [0.78, 0.57, 0.42], [0.55, 0.38, 0.26], [0.36, 0.24, 0.16]]
)
BICYCLE_COLOURS = np.array(
    [[0.08, 0.08, 0.08], [0.6, 0.1, 0.1], [0.1, 0.2, 0.6], [0.7, 0.7, 0.7]]
)
FACADE_COLOURS = np.array(
    [
        [0.76, 0.70, 0.58],
        [0.55, 0.27, 0.20],
        [0.60, 0.60, 0.62],
        [0.85, 0.84, 0.80],
        [0.45, 0.40, 0.36],
    ]
)
# Look-alikes: colours no labelled class wears (foliage green, teal, violet).
LOOKALIKE_COLOURS = np.array([[0.16, 0.42, 0.12], [0.08, 0.52, 0.52], [0.45, 0.20, 0.55]])

# Share of each class among the look-alikes (a third car-sized: one LiDAR beam slices a box and
# a car alike, the full LiDAR and the camera tell them apart).
LOOKALIKE_SHARE = {
    "car": 0.35,
    "truck": 0.1,
    "pedestrian": 0.15,
    "bicycle": 0.13,
    "traffic_cone": 0.13,
    "barrier": 0.14,
}

# Class-typical sizes (l, w, h) and spreads, close to nuScenes' means.
CLASS_SIZE = {
    "car": ((4.6, 1.95, 1.70), (0.35, 0.10, 0.12)),
    "truck": ((7.5, 2.50, 3.00), (1.40, 0.15, 0.35)),
    "pedestrian": ((0.70, 0.65, 1.75), (0.08, 0.07, 0.10)),
    "bicycle": ((1.75, 0.60, 1.70), (0.10, 0.05, 0.08)),
    "traffic_cone": ((0.42, 0.42, 0.80), (0.05, 0.00, 0.12)),
    "barrier": ((2.20, 0.50, 1.00), (0.30, 0.06, 0.10)),
}
# LiDAR reflectivity by class (look-alikes copy the class they mimic).
CLASS_REFLECTIVITY = {
    "car": 0.45,
    "truck": 0.5,
    "pedestrian": 0.3,
    "bicycle": 0.35,
    "traffic_cone": 0.85,
    "barrier": 0.6,
}

_GLASS = (0.10, 0.12, 0.15)
_WHITE_PAINT = (0.92, 0.92, 0.9)


def jitter_colour(rng, colour, amount=0.06):
    """A colour varied in brightness and hue, so no two objects wear exactly the same."""
    return np.clip(
        colour * (1 + rng.uniform(-amount, amount)) + rng.uniform(-amount / 2, amount / 2, 3), 0, 1
    )


def class_size(rng, kind: str):
    """Size (l, w, h) of one object of a class: the class mean plus a spread, at least 60% of it."""
    mean, std = CLASS_SIZE[kind]
    s = np.asarray(mean) + rng.normal(0, 1, 3) * np.asarray(std)
    s = np.maximum(s, np.asarray(mean) * 0.6)
    if kind == "traffic_cone":
        s[1] = s[0]
    return s


def class_parts(rng, kind: str, size, rider: bool = True) -> list[Part]:
    """The parts of a labelled object of ``kind`` and ``size`` (a bicycle with or without rider)."""
    reflectivity = CLASS_REFLECTIVITY[kind] * rng.uniform(0.85, 1.15)
    if kind == "bicycle":
        return _bicycle_parts(rng, size, reflectivity, rider)
    if kind not in _CLASS_PARTS:
        raise ValueError(kind)
    return _CLASS_PARTS[kind](rng, size, reflectivity)


def _car_parts(rng, size, refl) -> list[Part]:
    """A body with lamps and, set back from the bonnet, a glass cab."""
    L, W, H = size
    col = jitter_colour(rng, CAR_COLOURS[rng.integers(len(CAR_COLOURS))])
    glass = np.array(_GLASS)
    body_h = H * rng.uniform(0.52, 0.6)
    cab_l = L * rng.uniform(0.5, 0.62)
    return [
        Part(
            (0, 0, -H / 2 + body_h / 2),
            (L / 2, W / 2, body_h / 2),
            BOX,
            Pattern.BODY,
            col,
            col * 0.35,
            refl,
        ),
        Part(
            (-0.15 * L, 0, -H / 2 + body_h + (H - body_h) / 2),
            (cab_l / 2, W * 0.44, (H - body_h) / 2),
            BOX,
            Pattern.GLASS,
            col,
            glass,
            refl * 0.6,
        ),
    ]


def _truck_parts(rng, size, refl) -> list[Part]:
    """A cab in front, a cargo box behind it on a dark chassis."""
    L, W, H = size
    col = jitter_colour(rng, TRUCK_COLOURS[rng.integers(len(TRUCK_COLOURS))])
    cargo = jitter_colour(rng, TRUCK_COLOURS[rng.integers(len(TRUCK_COLOURS))])
    cab_l = min(2.2, 0.3 * L)
    cab_h = H * rng.uniform(0.7, 0.85)
    chassis = 0.18 * H
    cargo_l = L - cab_l - 0.15
    dark = np.array([0.08, 0.08, 0.08])
    return [
        Part(
            (L / 2 - cab_l / 2, 0, -H / 2 + cab_h / 2),
            (cab_l / 2, W / 2, cab_h / 2),
            BOX,
            Pattern.CAB,
            col,
            np.array(_GLASS),
            refl,
        ),
        Part(
            (-L / 2 + cargo_l / 2, 0, -H / 2 + chassis + (H - chassis) / 2),
            (cargo_l / 2, W / 2, (H - chassis) / 2),
            BOX,
            Pattern.CARGO,
            cargo,
            cargo * 0.8,
            refl,
        ),
        Part(
            (-L / 2 + cargo_l / 2, 0, -H / 2 + chassis / 2),
            (cargo_l / 2, W * 0.42, chassis / 2),
            BOX,
            Pattern.PLAIN,
            dark,
            dark,
            0.2,
        ),
    ]


def _pedestrian_parts(rng, size, refl) -> list[Part]:
    """Legs, torso and a head with a face (the face shows which way the person looks)."""
    L, W, H = size
    shirt = jitter_colour(rng, SHIRT_COLOURS[rng.integers(len(SHIRT_COLOURS))])
    pants = jitter_colour(rng, PANTS_COLOURS[rng.integers(len(PANTS_COLOURS))])
    skin = SKIN_COLOURS[rng.integers(len(SKIN_COLOURS))]
    leg_h, torso_h = 0.47 * H, 0.38 * H
    head_h = H - leg_h - torso_h
    return [
        Part(
            (0, 0, -H / 2 + leg_h / 2),
            (L * 0.3, W * 0.36, leg_h / 2),
            BOX,
            Pattern.PLAIN,
            pants,
            pants,
            refl,
        ),
        Part(
            (0, 0, -H / 2 + leg_h + torso_h / 2),
            (L / 2, W / 2, torso_h / 2),
            BOX,
            Pattern.PLAIN,
            shirt,
            shirt,
            refl,
        ),
        Part(
            (0, 0, H / 2 - head_h / 2),
            (L * 0.22, W * 0.24, head_h / 2),
            BOX,
            Pattern.HEAD,
            skin,
            HAIR,
            refl,
        ),
    ]


def _bicycle_parts(rng, size, refl, rider: bool) -> list[Part]:
    """Wheels and frame, with a rider's torso and head on top, or a handlebar when parked."""
    L, W, H = size
    frame = jitter_colour(rng, BICYCLE_COLOURS[rng.integers(4)])
    if rider:
        shirt = jitter_colour(rng, SHIRT_COLOURS[rng.integers(len(SHIRT_COLOURS))])
        skin = SKIN_COLOURS[rng.integers(len(SKIN_COLOURS))]
        wheel_h = 0.42 * H
        torso_h = 0.4 * H
        head_h = H - wheel_h - torso_h
        return [
            Part(
                (0, 0, -H / 2 + wheel_h / 2),
                (L / 2, 0.1, wheel_h / 2),
                BOX,
                Pattern.PLAIN,
                frame,
                frame,
                refl,
            ),
            Part(
                (-0.08 * L, 0, -H / 2 + wheel_h + torso_h / 2),
                (0.2 * L, W / 2, torso_h / 2),
                BOX,
                Pattern.PLAIN,
                shirt,
                shirt,
                0.3,
            ),
            Part(
                (-0.04 * L, 0, H / 2 - head_h / 2),
                (0.09 * L, 0.13, head_h / 2),
                BOX,
                Pattern.PLAIN,
                skin,
                skin,
                0.3,
            ),
        ]
    bar_h = 0.15
    return [
        Part(
            (0, 0, -H / 2 + (H - bar_h) / 2),
            (L / 2, 0.1, (H - bar_h) / 2),
            BOX,
            Pattern.PLAIN,
            frame,
            frame,
            refl,
        ),
        Part(
            (0.38 * L, 0, H / 2 - bar_h / 2),
            (0.05, W / 2, bar_h / 2),
            BOX,
            Pattern.PLAIN,
            frame,
            frame,
            refl,
        ),
    ]


def _cone_parts(rng, size, refl) -> list[Part]:
    """An orange cylinder with white bands."""
    L, W, H = size
    col = jitter_colour(rng, np.array([0.95, 0.36, 0.05]), 0.04)
    return [Part((0, 0, 0), (L / 2, L / 2, H / 2), CYLINDER, Pattern.CONE, col,
                 np.array(_WHITE_PAINT), refl)]


def _barrier_parts(rng, size, refl) -> list[Part]:
    """A striped block: red and white, or grey and yellow."""
    L, W, H = size
    if rng.random() < 0.6:
        colours = jitter_colour(rng, np.array([0.75, 0.08, 0.06])), np.array(_WHITE_PAINT)
    else:
        colours = jitter_colour(rng, np.array([0.62, 0.62, 0.6])), np.array([0.95, 0.75, 0.1])
    return [Part((0, 0, 0), (L / 2, W / 2, H / 2), BOX, Pattern.STRIPES, *colours, refl)]


_CLASS_PARTS = {
    "car": _car_parts,
    "truck": _truck_parts,
    "pedestrian": _pedestrian_parts,
    "traffic_cone": _cone_parts,
    "barrier": _barrier_parts,
}


def tree_parts(rng, r: float, h: float) -> list[Part]:
    """A trunk (cylinder) and, mostly, a foliage crown well above head height."""
    bark = jitter_colour(rng, np.array([0.33, 0.24, 0.15]))
    parts = [Part((0, 0, 0), (r, r, h / 2), CYLINDER, Pattern.BARK, bark, bark * 0.6, 0.3)]
    if rng.random() < 0.7:
        crown_w, crown_h = rng.uniform(2.0, 4.0), rng.uniform(1.5, 3.0)
        leaves = jitter_colour(rng, np.array([0.18, 0.36, 0.12]))
        parts.append(
            Part(
                (0, 0, h / 2 + crown_h / 2 - 0.3),
                (crown_w / 2, crown_w / 2, crown_h / 2),
                BOX,
                Pattern.FOLIAGE,
                leaves,
                leaves,
                0.25,
            )
        )
    return parts
