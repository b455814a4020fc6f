"""Floor plans of the eNavi world: three maps, their furniture, textures and the person's paths.

``office_a`` is the map for training and in-distribution tests; ``lab_b`` and ``hallway_c`` are
held out for generalisation, as the eNavi protocol prescribes. Each map has three person paths:
``P1`` simple (long straights, gentle turns), ``P2`` and ``P3`` with more and sharper turns.
Paths are waypoint polylines, rounded by corner cutting and resampled by arc length; every path
keeps at least :data:`PATH_CLEARANCE_M` from walls and furniture (a test checks it), so the
person never walks through an obstacle and a follower one metre and a half behind has room.

Geometry lives in the map frame (metres, x east, y north, yaw counter-clockwise). Walls are full
height line segments; furniture is oriented boxes standing on the floor.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from enavi_sim.render import PRISM_BOX, PRISM_FIELDS, WALL_FIELDS, SceneArrays, surface_shade
from enavi_sim.textures import build_atlas, texture_names

__all__ = [
    "MAP_NAMES",
    "PATH_CLEARANCE_M",
    "PATH_NAMES",
    "Box",
    "MapSpec",
    "Path2D",
    "Wall",
    "get_map",
    "person_textures",
]

PATH_NAMES = ("P1", "P2", "P3")
"""The person's routes on every map: P1 simple, P2 and P3 with more turns."""
PATH_CLEARANCE_M = 0.8
"""Least distance from any path point to a wall or a piece of furniture."""

FloatArray = npt.NDArray[np.float64]


@dataclasses.dataclass(frozen=True)
class Wall:
    """A full-height wall segment from (x0, y0) to (x1, y1) with a texture."""

    x0: float
    y0: float
    x1: float
    y1: float
    texture: str


@dataclasses.dataclass(frozen=True)
class Box:
    """A piece of furniture: an oriented box on the floor.

    Attributes:
        x: centre x, m.
        y: centre y, m.
        length_m: extent along its own x axis, m.
        width_m: extent along its own y axis, m.
        height_m: height above the floor, m.
        yaw_rad: orientation of its x axis.
        side_texture: texture of the vertical faces.
        top_texture: texture of the top.
    """

    x: float
    y: float
    length_m: float
    width_m: float
    height_m: float
    yaw_rad: float
    side_texture: str
    top_texture: str


class Path2D:
    """A smooth walking route, resampled every ``step_m`` metres of arc length.

    Args:
        waypoints: the route's corners, metres, in walking order.
        step_m: resampling step.
        smoothing_passes: corner-cutting (Chaikin) passes that round the corners.
        corner_m: how far from each corner the rounding starts (at most a third of a segment):
            corners stay local whatever the segment lengths.
    """

    def __init__(
        self,
        waypoints: Sequence[tuple[float, float]],
        step_m: float = 0.05,
        smoothing_passes: int = 4,
        corner_m: float = 1.0,
    ) -> None:
        points = _with_corner_guards(np.asarray(waypoints, dtype=np.float64), corner_m)
        for _ in range(smoothing_passes):
            q = 0.75 * points[:-1] + 0.25 * points[1:]
            r = 0.25 * points[:-1] + 0.75 * points[1:]
            middle = np.empty((2 * len(q), 2))
            middle[0::2] = q
            middle[1::2] = r
            points = np.vstack([points[:1], middle, points[-1:]])
        seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
        arc = np.concatenate([[0.0], np.cumsum(seg)])
        self.length_m = float(arc[-1])
        samples = np.arange(0.0, self.length_m, step_m)
        self.s_m = samples
        self.xy = np.stack(
            [np.interp(samples, arc, points[:, 0]), np.interp(samples, arc, points[:, 1])], axis=1
        )
        tangent = np.gradient(self.xy, axis=0)
        self.heading = np.unwrap(np.arctan2(tangent[:, 1], tangent[:, 0]))
        self.step_m = step_m

    def at(self, s_m: float) -> tuple[float, float, float]:
        """Position and heading at arc length ``s_m`` (clamped to the route)."""
        s = min(max(s_m, 0.0), self.s_m[-1])
        x = float(np.interp(s, self.s_m, self.xy[:, 0]))
        y = float(np.interp(s, self.s_m, self.xy[:, 1]))
        heading = float(np.interp(s, self.s_m, self.heading))
        return x, y, heading

    def curvature_at(self, s_m: float) -> float:
        """Absolute heading change per metre around ``s_m``, rad/m."""
        ahead = self.at(s_m + 0.5)[2]
        behind = self.at(s_m - 0.5)[2]
        return abs(ahead - behind)


@dataclasses.dataclass(frozen=True)
class MapSpec:
    """One floor plan.

    Attributes:
        name: map name (``office_a``, ``lab_b``, ``hallway_c``).
        walls: wall segments.
        boxes: furniture.
        floor_texture: texture of the floor.
        ceiling_texture: texture of the ceiling.
        ceiling_m: ceiling height, m.
        paths: waypoint lists of P1, P2, P3.
        calibration_spot: (x, y, yaw) where the robot stands for calibration episodes.
    """

    name: str
    walls: tuple[Wall, ...]
    boxes: tuple[Box, ...]
    floor_texture: str
    ceiling_texture: str
    ceiling_m: float
    paths: dict[str, tuple[tuple[float, float], ...]]
    calibration_spot: tuple[float, float, float]

    def path(self, name: str) -> Path2D:
        """The smoothed route ``name`` (``P1``, ``P2`` or ``P3``)."""
        return _path(self.name, name)

    def segments(self) -> FloatArray:
        """(N, 4) every obstacle edge: walls and the four sides of each box, m (read-only)."""
        return _obstacles(self.name)[0]

    def segment_heights(self) -> FloatArray:
        """(N,) height of each edge of :meth:`segments`: inf for walls, the box's for box sides."""
        return _obstacles(self.name)[1]

    def clearance(self, xy: FloatArray) -> FloatArray:
        """Distance from each point (N, 2) to the nearest wall or furniture edge, m.

        Points inside a box get a negative distance.
        """
        points = np.atleast_2d(np.asarray(xy, dtype=np.float64))
        distance = _segment_distance(points, self.segments())
        boxes = _obstacles(self.name)[2]
        if len(boxes):
            # inside test: (N, B) local coordinates against half extents
            dx = points[:, None, 0] - boxes[None, :, 0]
            dy = points[:, None, 1] - boxes[None, :, 1]
            local_x = boxes[None, :, 2] * dx + boxes[None, :, 3] * dy
            local_y = -boxes[None, :, 3] * dx + boxes[None, :, 2] * dy
            inside = ((np.abs(local_x) < boxes[None, :, 4]) & (np.abs(local_y) < boxes[None, :, 5])).any(
                axis=1
            )
            distance = np.where(inside, -distance, distance)
        return distance

    def line_of_sight(
        self, a: tuple[float, float], b: tuple[float, float], eye_height_m: float, target_height_m: float
    ) -> bool:
        """True when no wall, and no box taller than the sight line, cuts the segment a-b."""
        segments = self.segments()
        rx, ry = b[0] - a[0], b[1] - a[1]
        sx = segments[:, 2] - segments[:, 0]
        sy = segments[:, 3] - segments[:, 1]
        denom = rx * sy - ry * sx
        qx = segments[:, 0] - a[0]
        qy = segments[:, 1] - a[1]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (qx * sy - qy * sx) / denom
            u = (qx * ry - qy * rx) / denom
        crossing = (np.abs(denom) > 1e-12) & (t >= 0.0) & (t <= 1.0) & (u >= 0.0) & (u <= 1.0)
        line_height = eye_height_m + t * (target_height_m - eye_height_m)
        return not bool(np.any(crossing & (line_height < self.segment_heights())))

    def scene_arrays(self, extra_textures: Sequence[str] = ()) -> SceneArrays:
        """Pack the map for the renderer; ``extra_textures`` (the person's) join the atlas."""
        return _scene_arrays(self.name, tuple(extra_textures))


def _with_corner_guards(points: FloatArray, corner_m: float) -> FloatArray:
    """Add a point ``corner_m`` after the start and before the end of every segment."""
    rows = [points[0]]
    for a, b in zip(points[:-1], points[1:], strict=True):
        length = float(np.linalg.norm(b - a))
        guard = min(corner_m, length / 3.0) / max(length, 1e-9)
        rows.extend([a + guard * (b - a), b - guard * (b - a), b])
    return np.asarray(rows)


def _box_corners(box: Box) -> FloatArray:
    c, s = math.cos(box.yaw_rad), math.sin(box.yaw_rad)
    half = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]], np.float64) * (box.length_m / 2, box.width_m / 2)
    rotation = np.array([[c, -s], [s, c]])
    return half @ rotation.T + (box.x, box.y)


def _segment_distance(points: FloatArray, segments: FloatArray) -> FloatArray:
    a = segments[None, :, 0:2]
    e = segments[None, :, 2:4] - a
    w = points[:, None, :] - a
    length2 = np.maximum((e * e).sum(-1), 1e-12)
    s = np.clip((w * e).sum(-1) / length2, 0.0, 1.0)
    nearest = a + s[..., None] * e
    return np.sqrt(((points[:, None, :] - nearest) ** 2).sum(-1)).min(axis=1)


@functools.cache
def _obstacles(map_name: str) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Edges (N, 4), edge heights (N,), and boxes (B, 6: x, y, cos, sin, half length, half width)."""
    spec = get_map(map_name)
    rows = [(w.x0, w.y0, w.x1, w.y1) for w in spec.walls]
    heights = [math.inf] * len(spec.walls)
    for box in spec.boxes:
        corners = _box_corners(box)
        rows.extend((*corners[k], *corners[(k + 1) % 4]) for k in range(4))
        heights.extend([box.height_m] * 4)
    boxes = np.array(
        [
            (b.x, b.y, math.cos(b.yaw_rad), math.sin(b.yaw_rad), b.length_m / 2, b.width_m / 2)
            for b in spec.boxes
        ],
        dtype=np.float64,
    ).reshape(-1, 6)
    segments = np.asarray(rows, dtype=np.float64)
    height_array = np.asarray(heights, dtype=np.float64)
    for array in (segments, height_array, boxes):
        array.flags.writeable = False
    return segments, height_array, boxes


def _polyline(points: Sequence[tuple[float, float]], texture: str, closed: bool = True) -> list[Wall]:
    walls = [
        Wall(points[k][0], points[k][1], points[k + 1][0], points[k + 1][1], texture)
        for k in range(len(points) - 1)
    ]
    if closed:
        walls.append(Wall(points[-1][0], points[-1][1], points[0][0], points[0][1], texture))
    return walls


def _office_a() -> MapSpec:
    # A 16 x 10 m open-plan office around a central meeting room: a ring of 3.5-5 m wide bands.
    walls = [
        Wall(0, 0, 16, 0, "posters_white"),
        Wall(16, 0, 16, 10, "plaster_green"),
        Wall(16, 10, 0, 10, "posters_white"),
        Wall(0, 10, 0, 0, "plaster_white"),
        *_polyline([(5, 3.5), (11, 3.5), (11, 6.5), (5, 6.5)], "wood_panels"),
    ]
    boxes = [
        Box(3.0, 0.4, 1.6, 0.8, 0.75, 0.0, "cabinet_wood", "cabinet_wood"),
        Box(7.5, 0.4, 1.6, 0.8, 0.75, 0.0, "cabinet_wood", "cabinet_wood"),
        Box(12.0, 0.4, 1.6, 0.8, 0.75, 0.0, "cabinet_wood", "cabinet_wood"),
        Box(4.0, 9.7, 1.2, 0.6, 1.2, 0.0, "cabinet_grey", "cabinet_grey"),
        Box(9.0, 9.7, 1.2, 0.6, 1.2, 0.0, "cabinet_grey", "cabinet_grey"),
        Box(13.0, 9.7, 1.2, 0.6, 1.2, 0.0, "cabinet_grey", "cabinet_grey"),
        Box(15.5, 5.0, 2.0, 0.9, 0.8, math.pi / 2, "sofa_blue", "sofa_blue"),
        Box(15.6, 0.4, 0.5, 0.5, 1.3, 0.0, "plant_green", "plant_green"),
        Box(0.45, 9.55, 0.5, 0.5, 1.3, 0.0, "plant_green", "plant_green"),
        Box(0.5, 5.0, 0.8, 1.4, 0.6, 0.0, "box_cardboard", "box_cardboard"),
        Box(8.0, 3.15, 1.2, 0.4, 0.9, 0.0, "cabinet_grey", "cabinet_grey"),
    ]
    paths = {
        "P1": ((1.8, 1.9), (13.6, 1.9), (13.6, 8.2), (2.5, 8.2), (2.2, 3.0)),
        "P2": (
            (1.8, 2.2),
            (4.5, 1.8),
            (7.0, 2.2),
            (9.5, 1.7),
            (12.5, 2.2),
            (13.4, 3.6),
            (12.6, 5.6),
            (13.9, 7.4),
            (11.5, 8.4),
            (8.0, 7.7),
            (4.5, 8.5),
            (2.4, 7.4),
            (3.2, 5.0),
            (2.0, 3.4),
        ),
        "P3": (
            (2.0, 1.9),
            (6.0, 2.3),
            (9.0, 1.8),
            (13.5, 2.0),
            (13.6, 5.0),
            (12.2, 6.0),
            (13.8, 7.2),
            (13.0, 8.4),
            (9.0, 7.8),
            (7.0, 8.6),
            (3.0, 8.3),
            (2.0, 6.5),
            (3.5, 5.0),
            (2.0, 4.0),
            (3.2, 2.3),
            (6.0, 1.8),
            (10.0, 2.2),
        ),
    }
    return MapSpec(
        name="office_a",
        walls=tuple(walls),
        boxes=tuple(boxes),
        floor_texture="carpet_grey",
        ceiling_texture="ceiling",
        ceiling_m=2.7,
        paths=paths,
        calibration_spot=(2.5, 5.0, 0.0),
    )


def _lab_b() -> MapSpec:
    # A 13 x 12 m lab: benches in an island, two pillars, brick and painted walls, tiled floor.
    walls = [
        Wall(0, 0, 13, 0, "bricks"),
        Wall(13, 0, 13, 12, "plaster_blue"),
        Wall(13, 12, 0, 12, "bricks"),
        Wall(0, 12, 0, 0, "posters_yellow"),
    ]
    boxes = [
        Box(6.5, 6.0, 4.0, 1.6, 0.9, 0.0, "cabinet_grey", "cabinet_grey"),
        Box(9.0, 4.6, 0.5, 0.5, 2.7, 0.0, "plaster_white", "plaster_white"),
        Box(4.0, 7.9, 0.5, 0.5, 2.7, 0.0, "plaster_white", "plaster_white"),
        Box(12.6, 3.0, 0.8, 2.0, 1.0, 0.0, "cabinet_wood", "cabinet_wood"),
        Box(0.4, 8.0, 0.8, 2.0, 1.0, 0.0, "cabinet_wood", "cabinet_wood"),
        Box(6.5, 11.6, 2.5, 0.8, 0.75, 0.0, "cabinet_grey", "cabinet_grey"),
        Box(0.7, 11.2, 1.0, 1.0, 0.7, 0.3, "box_cardboard", "box_cardboard"),
        Box(12.3, 11.4, 0.6, 0.6, 1.3, 0.0, "plant_green", "plant_green"),
    ]
    paths = {
        "P1": ((1.5, 1.9), (10.8, 1.9), (11.0, 10.0), (2.5, 10.0)),
        "P2": (
            (1.5, 2.0),
            (5.0, 1.6),
            (8.5, 2.4),
            (10.8, 4.2),
            (9.3, 6.2),
            (11.0, 8.0),
            (8.0, 10.0),
            (4.8, 9.0),
            (2.2, 10.2),
            (1.8, 6.5),
            (3.0, 4.8),
        ),
        "P3": (
            (1.6, 1.8),
            (6.5, 2.2),
            (10.5, 1.8),
            (11.2, 5.0),
            (10.0, 6.0),
            (11.2, 7.3),
            (8.0, 10.2),
            (4.5, 9.8),
            (2.0, 8.8),
            (2.8, 6.0),
            (1.8, 4.0),
            (4.5, 2.3),
            (8.5, 2.0),
            (11.0, 3.2),
        ),
    }
    return MapSpec(
        name="lab_b",
        walls=tuple(walls),
        boxes=tuple(boxes),
        floor_texture="floor_tiles",
        ceiling_texture="ceiling",
        ceiling_m=2.7,
        paths=paths,
        calibration_spot=(2.0, 6.0, 0.0),
    )


def _hallway_c() -> MapSpec:
    # A 20 x 12 m loop of 3 m wide corridors around a central block, with an alcove.
    walls = [
        *_polyline([(0, 0), (20, 0), (20, 12), (0, 12)], "wood_panels"),
        *_polyline(
            [(3, 3), (17, 3), (17, 9), (10.5, 9), (10.5, 7.5), (8.5, 7.5), (8.5, 9), (3, 9)], "posters_yellow"
        ),
    ]
    boxes = [
        Box(6.0, 0.3, 2.0, 0.6, 0.45, 0.0, "cabinet_wood", "cabinet_wood"),
        Box(14.0, 0.3, 2.0, 0.6, 0.45, 0.0, "cabinet_wood", "cabinet_wood"),
        Box(19.7, 6.0, 1.6, 0.6, 1.1, math.pi / 2, "cabinet_grey", "cabinet_grey"),
        Box(10.0, 11.7, 2.0, 0.6, 0.45, 0.0, "cabinet_wood", "cabinet_wood"),
        Box(0.35, 6.0, 0.5, 0.5, 1.3, 0.0, "plant_green", "plant_green"),
        Box(19.6, 0.4, 0.6, 0.6, 0.8, 0.2, "box_cardboard", "box_cardboard"),
        Box(9.5, 8.0, 1.0, 0.6, 0.5, 0.0, "sofa_blue", "sofa_blue"),
    ]
    paths = {
        "P1": ((1.5, 1.5), (18.5, 1.5), (18.5, 10.5), (4.0, 10.5)),
        "P2": (
            (1.5, 1.6),
            (5.0, 1.4),
            (9.0, 1.9),
            (13.0, 1.5),
            (18.3, 1.6),
            (18.6, 5.0),
            (18.2, 7.5),
            (18.5, 10.4),
            (14.0, 10.6),
            (10.0, 10.2),
            (6.0, 10.7),
            (1.5, 10.4),
            (1.5, 6.0),
        ),
        "P3": (
            (1.5, 1.5),
            (6.0, 1.9),
            (10.0, 1.2),
            (15.0, 1.9),
            (18.6, 1.5),
            (18.0, 4.0),
            (18.5, 6.5),
            (18.0, 9.0),
            (18.5, 10.6),
            (12.0, 10.2),
            (7.5, 10.7),
            (3.0, 10.5),
            (1.5, 10.2),
            (1.4, 8.0),
            (1.8, 5.5),
            (1.3, 3.5),
            (3.0, 1.6),
            (8.0, 1.5),
        ),
    }
    return MapSpec(
        name="hallway_c",
        walls=tuple(walls),
        boxes=tuple(boxes),
        floor_texture="floor_wood",
        ceiling_texture="ceiling",
        ceiling_m=2.7,
        paths=paths,
        calibration_spot=(1.5, 1.5, 0.0),
    )


_MAKERS = {"office_a": _office_a, "lab_b": _lab_b, "hallway_c": _hallway_c}
MAP_NAMES = tuple(_MAKERS)
"""The maps: ``office_a`` (training, in-distribution) and ``lab_b``, ``hallway_c`` (held out)."""


@functools.cache
def get_map(name: str) -> MapSpec:
    """The map called ``name``.

    Raises:
        KeyError: no such map.
    """
    return _MAKERS[name]()


@functools.cache
def _path(map_name: str, path_name: str) -> Path2D:
    return Path2D(get_map(map_name).paths[path_name])


def person_textures() -> tuple[str, ...]:
    """Textures the subjects wear (added to every scene's atlas)."""
    return tuple(n for n in texture_names() if n.startswith(("s1_", "s2_")) or n in ("skin", "shoes"))


@functools.cache
def _scene_arrays(map_name: str, extra_textures: tuple[str, ...]) -> SceneArrays:
    spec = get_map(map_name)
    names: list[str] = []
    for name in (
        spec.floor_texture,
        spec.ceiling_texture,
        *(w.texture for w in spec.walls),
        *(b.side_texture for b in spec.boxes),
        *(b.top_texture for b in spec.boxes),
        *extra_textures,
    ):
        if name not in names:
            names.append(name)
    atlas = build_atlas(tuple(names))
    walls = np.zeros((len(spec.walls), WALL_FIELDS), np.float64)
    for i, w in enumerate(spec.walls):
        length = math.hypot(w.x1 - w.x0, w.y1 - w.y0)
        # the wall's normal that faces the room interior is not known; shade both sides alike
        normal_x, normal_y = -(w.y1 - w.y0) / length, (w.x1 - w.x0) / length
        shade = 0.5 * (surface_shade(normal_x, normal_y, 0.0) + surface_shade(-normal_x, -normal_y, 0.0))
        walls[i] = (w.x0, w.y0, w.x1, w.y1, atlas.index(w.texture), shade, 0.0, 0.0)
    prisms = np.zeros((len(spec.boxes), PRISM_FIELDS), np.float64)
    for i, b in enumerate(spec.boxes):
        prisms[i] = (
            PRISM_BOX,
            b.x,
            b.y,
            b.length_m / 2,
            b.width_m / 2,
            math.cos(b.yaw_rad),
            math.sin(b.yaw_rad),
            0.0,
            b.height_m,
            atlas.index(b.side_texture),
            atlas.index(b.top_texture),
            0.0,
        )
    return SceneArrays(
        walls=walls,
        prisms=prisms,
        floor_texture=atlas.index(spec.floor_texture),
        ceiling_texture=atlas.index(spec.ceiling_texture),
        ceiling_m=spec.ceiling_m,
        atlas=atlas,
    )
