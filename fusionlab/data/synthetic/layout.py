"""The layout of one scene: a road with sidewalks, then what stands along it, drawn in a fixed
order from one generator seeded by the sample key.

Each builder below adds one kind of content (buildings and walls, poles and trees, roadworks,
vehicles, cyclists and pedestrians, street furniture, look-alikes). The order of the builders
and of every draw inside them is the generator's output: changing it changes every sample (and
then ``GENERATOR_VERSION`` must change).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from ...seeding import rng_for
from .parts import (
    BOX,
    CLASS_REFLECTIVITY,
    CYLINDER,
    FACADE_COLOURS,
    LOOKALIKE_COLOURS,
    LOOKALIKE_SHARE,
    Part,
    Pattern,
    class_parts,
    class_size,
    jitter_colour,
    tree_parts,
)
from .scene import Road, Roadside, Scene, SceneBuilder
from .surfaces import ground_palette

if TYPE_CHECKING:
    from .params import WorldParams


def build_scene(key: str, params: WorldParams) -> Scene:
    """The scene of one sample key (the same bits every time)."""
    rng = rng_for(key, "synthesis.scene", params.seed)
    road, ego_speed, ego_yaw_rate = _draw_road(rng)
    builder = SceneBuilder(params, rng, road)
    for side in road.sides:
        _add_infrastructure(builder, side)
    density = params.density
    if rng.random() < 0.4 * min(density, 2):
        _add_roadworks(builder)
    _add_vehicles(builder, density)
    _add_people(builder, density)
    _add_street_furniture(builder, density)
    _add_lookalikes(builder, params.lookalikes)
    return Scene(
        primitives=builder.primitives(),
        owner_box=np.array(builder.owner_box, np.int64),
        owner_kind=builder.owner_kind,
        boxes=builder.boxes(),
        road=road,
        ego_speed=ego_speed,
        ego_yaw_rate=ego_yaw_rate,
        **_draw_light_and_texture(rng),
        ground_z=-params.lidar_height,
    )


def _draw_road(rng):
    """The road through the ego position, and the ego's speed and yaw rate (drawn between the
    lanes and the roadsides)."""
    lane_width = rng.uniform(3.2, 3.7)
    lanes = int(rng.choice([1, 2], p=[0.35, 0.65]))
    ego_lateral = -(int(rng.integers(lanes)) + 0.5) * lane_width
    road_yaw = rng.uniform(-0.06, 0.06)
    ego_speed = 0.0 if rng.random() < 0.2 else rng.uniform(3.0, 13.0)
    ego_yaw_rate = rng.normal(0, 0.03)
    sides = {side: _draw_roadside(rng, lanes * lane_width) for side in (1, -1)}
    return Road(road_yaw, lane_width, lanes, ego_lateral, sides), ego_speed, ego_yaw_rate


def _draw_roadside(rng, road_half: float) -> Roadside:
    """Parking strip, sidewalk and what lies beyond it on one side of a road."""
    parking = 2.4 if rng.random() < 0.6 else 0.0
    curb = road_half + parking
    outer = curb + rng.uniform(2.0, 4.0)
    beyond = str(rng.choice(["buildings", "lot", "grass"], p=[0.5, 0.25, 0.25]))
    far = outer + (rng.uniform(0.5, 4.0) if beyond == "buildings" else rng.uniform(14, 24))
    return Roadside(parking=parking, curb=curb, outer=outer, beyond=beyond, far=far)


def _draw_light_and_texture(rng) -> dict:
    """The sun, the sky, the ground's colours, the noise texture and the haze (Scene fields)."""
    sun_el, sun_az = rng.uniform(0.4, 1.2), rng.uniform(-np.pi, np.pi)
    sun = np.array(
        [np.cos(sun_el) * np.cos(sun_az), np.cos(sun_el) * np.sin(sun_az), np.sin(sun_el)]
    )
    texture = rng.uniform(-1, 1, (256, 256))
    coarse = rng.uniform(-1, 1, (32, 32))
    texture = 0.5 * texture + 0.5 * np.kron(coarse, np.ones((8, 8)))
    return {
        "sun": sun,
        "sky_horizon": np.clip(np.array([0.78, 0.84, 0.90]) + rng.uniform(-0.06, 0.06, 3), 0, 1),
        "sky_zenith": np.clip(np.array([0.35, 0.55, 0.86]) + rng.uniform(-0.08, 0.08, 3), 0, 1),
        "ground_palette": ground_palette(rng),
        "texture": texture,
        "haze": rng.uniform(120, 260),
    }


def _velocity(yaw, speed):
    return (speed * np.cos(yaw), speed * np.sin(yaw))


def _place(
    builder: SceneBuilder,
    kind,
    s,
    d,
    yaw,
    vel=(0.0, 0.0),
    attribute="",
    rider=True,
    tries=1,
    jitter=(0.0, 0.0),
):
    """Try up to ``tries`` times to place one labelled object of ``kind`` near road-frame (s, d);
    its size if placed, else None."""
    rng = builder.rng
    for _ in range(tries):
        ss = s + rng.uniform(-jitter[0], jitter[0])
        dd = d + rng.uniform(-jitter[1], jitter[1])
        size = class_size(rng, kind)
        if kind == "bicycle" and not rider:
            size[2] = rng.uniform(1.0, 1.2)
        if builder.add_owner(
            kind, builder.xy(ss, dd), size, yaw, class_parts(rng, kind, size, rider), vel, attribute
        ):
            return size
    return None


# --- infrastructure: buildings, walls, poles, trunks (unlabelled) ------------------------------


def _add_infrastructure(builder: SceneBuilder, side: int) -> None:
    """Buildings or a wall beyond the sidewalk, poles and trees along it, trees on grass."""
    roadside = builder.road.sides[side]
    if roadside.beyond == "buildings":
        _add_buildings(builder, side)
    else:
        _add_walls(builder, side)
    _add_poles_and_trees(builder, side)
    if roadside.beyond == "grass":
        _add_grass_trees(builder, side)


def _add_buildings(builder: SceneBuilder, side: int) -> None:
    """A row of buildings with windowed facades, mostly close together."""
    rng, road, roadside = builder.rng, builder.road, builder.road.sides[side]
    k = builder.params.reach_scale
    s = rng.uniform(-80 * k, -60 * k)
    while s < 80 * k:
        length = rng.uniform(8, 30)
        depth, height = rng.uniform(8, 20), rng.uniform(4, 18)
        d = side * (roadside.far + depth / 2)
        col = jitter_colour(rng, FACADE_COLOURS[rng.integers(len(FACADE_COLOURS))])
        glass = np.array([0.15, 0.2, 0.28]) * rng.uniform(0.7, 1.3)
        facade = Part(
            (0, 0, 0), (length / 2, depth / 2, height / 2), BOX, Pattern.FACADE, col, glass, 0.35
        )
        builder.add_owner(
            "building",
            builder.xy(s + length / 2, d),
            (length, depth, height),
            road.yaw,
            [facade],
            labelled=False,
        )
        s += length + (rng.uniform(0, 3) if rng.random() < 0.7 else rng.uniform(6, 14))


def _add_walls(builder: SceneBuilder, side: int) -> None:
    """A wall at the far edge of the lot / grass, with gaps."""
    rng, road, roadside = builder.rng, builder.road, builder.road.sides[side]
    k = builder.params.reach_scale
    s = rng.uniform(-70 * k, -50 * k)
    while s < 70 * k:
        length, height = rng.uniform(10, 40), rng.uniform(1.2, 3.0)
        if rng.random() < 0.75:
            col = jitter_colour(rng, np.array([0.58, 0.57, 0.54]))
            half = (length / 2, 0.15, height / 2)
            wall = Part((0, 0, 0), half, BOX, Pattern.PLAIN, col, col, 0.4)
            builder.add_owner(
                "wall",
                builder.xy(s + length / 2, side * roadside.far),
                (length, 0.3, height),
                road.yaw,
                [wall],
                labelled=False,
            )
        s += length + rng.uniform(3, 10)


def _add_poles_and_trees(builder: SceneBuilder, side: int) -> None:
    """Poles and tree trunks along the sidewalk's outer edge."""
    rng, roadside = builder.rng, builder.road.sides[side]
    k = builder.params.reach_scale
    s = rng.uniform(-60 * k, -45 * k)
    while s < 60 * k:
        d = side * (roadside.outer - 0.5)
        if rng.random() < 0.5:
            r, h = rng.uniform(0.08, 0.16), rng.uniform(4.5, 8.0)
            col = jitter_colour(rng, np.array([0.45, 0.45, 0.48]))
            pole = Part((0, 0, 0), (r, r, h / 2), CYLINDER, Pattern.PLAIN, col, col, 0.5)
            builder.add_owner(
                "pole", builder.xy(s, d), (2 * r, 2 * r, h), 0.0, [pole], labelled=False
            )
        else:
            r, h = rng.uniform(0.12, 0.3), rng.uniform(3.6, 5.5)
            builder.add_owner(
                "trunk",
                builder.xy(s, d),
                (2 * r, 2 * r, h),
                0.0,
                tree_parts(rng, r, h),
                labelled=False,
            )
        s += rng.uniform(8, 22)


def _add_grass_trees(builder: SceneBuilder, side: int) -> None:
    """Trees scattered over the grass."""
    rng, roadside = builder.rng, builder.road.sides[side]
    k = builder.params.reach_scale
    for _ in range(rng.poisson(6 * k)):
        r, h = rng.uniform(0.15, 0.4), rng.uniform(3.6, 5.5)
        d = side * rng.uniform(roadside.outer + 1, roadside.far - 1)
        builder.add_owner(
            "trunk",
            builder.xy(rng.uniform(-45 * k, 45 * k), d),
            (2 * r, 2 * r, h),
            0.0,
            tree_parts(rng, r, h),
            labelled=False,
        )


# --- labelled objects ----------------------------------------------------------------------------


def _add_roadworks(builder: SceneBuilder) -> None:
    """A construction zone: cones in a row along a lane, mostly with barriers behind them."""
    rng, road = builder.rng, builder.road
    side = int(rng.choice([1, -1]))
    lane_edge = side * (road.half_width - rng.uniform(0.3, road.lane_width - 0.3))
    k = builder.params.reach_scale
    s0 = rng.uniform(-30 * k, 15 * k)
    for i in range(int(rng.integers(4, 9))):
        s = s0 + i * rng.uniform(1.8, 3.2)
        _place(builder, "traffic_cone", s, lane_edge, 0.0, attribute="")
    if rng.random() < 0.7:
        sb = s0 + rng.uniform(-2, 6)
        for _ in range(int(rng.integers(2, 6))):
            size = _place(
                builder,
                "barrier",
                sb,
                lane_edge + side * 1.2,
                road.yaw + rng.normal(0, 0.05),
                attribute="",
            )
            sb += (size[0] if size is not None else 2.2) + rng.uniform(0.2, 1.5)


def _add_vehicles(builder: SceneBuilder, density: float) -> None:
    """Moving traffic in every lane, then per side parked vehicles and a parking lot's."""
    _add_lane_traffic(builder, density)
    for side, roadside in builder.road.sides.items():
        if roadside.parking > 0:
            _add_parked_vehicles(builder, side, density)
        if roadside.beyond == "lot":
            _add_parking_lot(builder, side, density)


def _add_lane_traffic(builder: SceneBuilder, density: float) -> None:
    """Cars and some trucks in each lane at about the lane's speed, gaps shrinking with density."""
    rng, road = builder.rng, builder.road
    k = builder.params.reach_scale
    for lane in range(-road.lanes_per_side, road.lanes_per_side):
        d = (lane + 0.5) * road.lane_width
        yaw_l = road.traffic_yaw(d)
        lane_speed = rng.uniform(4, 14)
        s = rng.uniform(-45 * k, -30 * k)
        while s < 45 * k:
            kind = "truck" if rng.random() < 0.12 else "car"
            yaw = yaw_l + rng.normal(0, 0.03)
            speed = max(1.0, lane_speed + rng.normal(0, 1.0))
            size = _place(
                builder, kind, s, d + rng.normal(0, 0.25), yaw, _velocity(yaw, speed),
                "vehicle.moving",
            )
            s += (size[0] if size is not None else 4.5) + rng.uniform(10, 45) / density


def _add_parked_vehicles(builder: SceneBuilder, side: int, density: float) -> None:
    """Cars, trucks and bicycles along the parking strip (some cars parked facing the wrong way)."""
    rng, road = builder.rng, builder.road
    d = side * (road.half_width + road.sides[side].parking / 2)
    k = builder.params.reach_scale
    s = rng.uniform(-40 * k, -32 * k)
    while s < 40 * k:
        if rng.random() < 0.3 * min(density, 3):
            kind = "truck" if rng.random() < 0.1 else "car"
            yaw = (
                road.traffic_yaw(side * -1.0)
                + rng.normal(0, 0.04)
                + (np.pi if rng.random() < 0.15 else 0.0)
            )
            dd = d + rng.normal(0, 0.15)
            size = _place(builder, kind, s, dd, yaw, attribute="vehicle.parked")
            s += (size[0] if size is not None else 4.5) + rng.uniform(0.8, 3.0)
        elif rng.random() < 0.15:
            _place(
                builder,
                "bicycle",
                s,
                d + side * 0.6,
                road.yaw + rng.normal(0, 0.3),
                attribute="cycle.without_rider",
                rider=False,
            )
            s += 2.5
        else:
            s += rng.uniform(3, 8)


def _add_parking_lot(builder: SceneBuilder, side: int, density: float) -> None:
    """Up to two rows of stalls perpendicular to the road, cars nose or tail first."""
    rng, road, roadside = builder.rng, builder.road, builder.road.sides[side]
    k = builder.params.reach_scale
    for row_d in np.arange(roadside.outer + 3.0, roadside.far - 2.5, 6.0)[:2]:
        s = rng.uniform(-36 * k, -30 * k)
        while s < 36 * k:
            if rng.random() < 0.12 * min(density, 8):
                yaw = road.yaw + np.pi / 2 * rng.choice([1, -1]) + rng.normal(0, 0.04)
                _place(builder, "car", s, side * row_d, yaw, attribute="vehicle.parked")
            s += rng.uniform(2.6, 2.9)


def _add_people(builder: SceneBuilder, density: float) -> None:
    """Cyclists in the outer lanes, pedestrians on the sidewalks, lots and grass, and crossing."""
    _add_cyclists(builder, density)
    for side in builder.road.sides:
        _add_sidewalk_people(builder, side, density)
    _add_crossing_pedestrians(builder, density)


def _add_cyclists(builder: SceneBuilder, density: float) -> None:
    """Cyclists riding with the traffic at the road's edge, a few standing."""
    rng, road = builder.rng, builder.road
    k = builder.params.reach_scale
    for _ in range(rng.poisson(1.0 * density * k)):
        side = int(rng.choice([1, -1]))
        d = side * (road.half_width - 0.7)
        yaw = road.traffic_yaw(d) + rng.normal(0, 0.05)
        moving = rng.random() < 0.8
        _place(
            builder,
            "bicycle",
            rng.uniform(-32 * k, 32 * k),
            d,
            yaw,
            _velocity(yaw, rng.uniform(2, 6) if moving else 0.0),
            "cycle.with_rider",
            rider=True,
            tries=3,
            jitter=(3, 0.2),
        )


def _add_sidewalk_people(builder: SceneBuilder, side: int, density: float) -> None:
    """Pedestrians walking along or standing on one sidewalk, maybe a parked bicycle, and people
    on the lot or grass beyond it."""
    rng, road, roadside = builder.rng, builder.road, builder.road.sides[side]
    k = builder.params.reach_scale
    for _ in range(rng.poisson(2.5 * density * k)):
        d = side * rng.uniform(roadside.curb + 0.5, roadside.outer - 0.5)
        if rng.random() < 0.65:
            yaw = road.yaw + (0 if rng.random() < 0.5 else np.pi) + rng.normal(0, 0.1)
            _place(
                builder, "pedestrian", rng.uniform(-32 * k, 32 * k), d, yaw,
                _velocity(yaw, rng.uniform(0.7, 1.8)), "pedestrian.moving", tries=3,
                jitter=(2, 0.3),
            )
        else:
            _place(
                builder, "pedestrian", rng.uniform(-32 * k, 32 * k), d, rng.uniform(-np.pi, np.pi),
                attribute="pedestrian.standing", tries=3, jitter=(2, 0.3),
            )
    if rng.random() < 0.3 * k:
        _place(
            builder, "bicycle", rng.uniform(-32 * k, 32 * k), side * (roadside.outer - 1.2),
            road.yaw + np.pi / 2 + rng.normal(0, 0.2), attribute="cycle.without_rider",
            rider=False, tries=3, jitter=(3, 0.2),
        )
    if roadside.beyond in ("lot", "grass"):
        for _ in range(rng.poisson(1.5 * density * k)):
            yaw = rng.uniform(-np.pi, np.pi)
            moving = rng.random() < 0.6
            _place(
                builder, "pedestrian", rng.uniform(-32 * k, 32 * k),
                side * rng.uniform(roadside.outer + 1, roadside.far - 1), yaw,
                _velocity(yaw, rng.uniform(0.6, 1.6) if moving else 0.0),
                "pedestrian.moving" if moving else "pedestrian.standing", tries=3,
            )


def _add_crossing_pedestrians(builder: SceneBuilder, density: float) -> None:
    """Pedestrians crossing the road."""
    rng, road = builder.rng, builder.road
    road_half = road.half_width
    k = builder.params.reach_scale
    for _ in range(rng.poisson(0.6 * density * k)):
        yaw = road.yaw + np.pi / 2 * rng.choice([1, -1]) + rng.normal(0, 0.1)
        _place(
            builder,
            "pedestrian",
            rng.uniform(-30 * k, 30 * k),
            rng.uniform(-road_half, road_half),
            yaw,
            _velocity(yaw, rng.uniform(0.8, 1.6)),
            "pedestrian.moving",
            tries=3,
        )


def _add_street_furniture(builder: SceneBuilder, density: float) -> None:
    """Scattered cones and barriers at the curbs."""
    rng, road = builder.rng, builder.road
    k = builder.params.reach_scale
    for _ in range(rng.poisson(1.2 * density * k)):
        side = int(rng.choice([1, -1]))
        _place(
            builder,
            "traffic_cone",
            rng.uniform(-32 * k, 32 * k),
            side * (road.sides[side].curb + rng.uniform(0.3, 1.0)),
            0.0,
            tries=3,
        )
    for _ in range(rng.poisson(0.8 * density * k)):
        side = int(rng.choice([1, -1]))
        _place(
            builder,
            "barrier",
            rng.uniform(-32 * k, 32 * k),
            side * (road.sides[side].curb + 0.4),
            road.yaw + rng.normal(0, 0.05),
            tries=3,
        )


# --- look-alikes: class-sized boxes that no class looks like in the image ---------------------


def _add_lookalikes(builder: SceneBuilder, mean_count: float) -> None:
    """Every class has look-alikes, placed where that class stands, so only the image tells a
    far, sparsely hit object from its look-alike."""
    rng = builder.rng
    count = rng.poisson(mean_count * builder.params.reach_scale) if mean_count > 0 else 0
    for _ in range(count):
        _add_lookalike(builder)


def _add_lookalike(builder: SceneBuilder) -> None:
    """One unlabelled object of a class's size, in a colour no class wears; three tries to place
    it. With probability ``lookalike_parts`` it is built from the class's own parts, so that the
    LiDAR sees exactly the class's shape and only the camera tells them apart; else one box."""
    rng, road = builder.rng, builder.road
    k = builder.params.reach_scale
    mimic = str(rng.choice(list(LOOKALIKE_SHARE), p=list(LOOKALIKE_SHARE.values())))
    side = int(rng.choice([1, -1]))
    size = class_size(rng, mimic)
    d, yaw_spread = _lookalike_lateral(rng, road, side, mimic)
    yaw = road.yaw + rng.normal(0, yaw_spread)
    ci = int(rng.integers(len(LOOKALIKE_COLOURS)))
    col = jitter_colour(rng, LOOKALIKE_COLOURS[ci])
    pattern = Pattern.FOLIAGE if ci == 0 else Pattern.PLAIN
    share = builder.params.lookalike_parts
    if share > 0 and rng.random() < share:  # no draw at 0: the box-only worlds keep their bits
        parts = [  # the class's own geometry and reflectivity, in the look-alike's paint
            p._replace(pattern=pattern, color=col, second_color=col * 0.7)
            for p in class_parts(rng, mimic, size)
        ]
    else:
        parts = None
    for _try in range(3):
        c = builder.xy(rng.uniform(-32 * k, 32 * k), d)
        if not builder.inside(c, 0.0):
            continue
        if parts is None:
            part = Part(
                (0, 0, 0),
                tuple(size / 2),
                BOX,
                pattern,
                col,
                col * 0.7,
                CLASS_REFLECTIVITY[mimic] * rng.uniform(0.85, 1.15),
            )
            if builder.add_owner(f"lookalike_{mimic}", c, size, yaw, [part], labelled=False):
                break
        elif builder.add_owner(f"lookalike_{mimic}", c, size, yaw, parts, labelled=False):
            break


def _lookalike_lateral(rng, road: Road, side: int, mimic: str):
    """Road-frame d where the mimicked class stands, and the spread of the look-alike's yaw
    (along the road; sidewalk look-alikes stand less neatly)."""
    roadside = road.sides[side]
    if mimic in ("car", "truck"):
        # A narrow roadside (buildings close behind the sidewalk) can leave far - 1.5 below
        # curb + 1.2: stand at the near edge then. The draw is still taken, so every sample
        # whose range was valid keeps its bits.
        low = roadside.curb + 1.2
        d = side * (
            road.half_width + roadside.parking / 2
            if roadside.parking > 0
            else rng.uniform(low, max(low, roadside.far - 1.5))
        )
        return d, 0.05
    if mimic in ("traffic_cone", "barrier"):
        return side * (roadside.curb + rng.uniform(0.3, 1.0)), 0.05
    if mimic == "bicycle" and rng.random() < 0.5:
        return side * (road.half_width - 0.7), 0.05
    return side * rng.uniform(roadside.curb + 0.5, roadside.outer - 0.4), 0.1
