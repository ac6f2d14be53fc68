"""Road layouts of the synthetic world: lane routes, stop lines and road sides.

World frame as in :mod:`trackenv.data.synthetic_world`. Layouts (one per sequence, drawn with
``RoadConfig.layout_weights``):

| layout | roads | what happens |
|---|---|---|
| ``straight`` | one two-way road, ``n`` lanes per direction | car following, oncoming traffic |
| ``curve`` | the same road with one or two arcs of radius ``R`` | turning with the road |
| ``intersection`` | two crossing two-way roads with traffic lights | queues, stops, starts, turns |

A route is a lane centre line sampled every ``sample_step`` metres; the road sides are the lines
along which cars park and clutter stands (:mod:`trackenv.data.synthetic_traffic`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from trackenv.data.synthetic_scene import LAYOUTS, SceneConfig


@dataclass(frozen=True)
class _Routes:
    """All routes of a layout, resampled every ``step`` metres and packed end to end.

    ``xy (P, 2)``, ``heading (P,)`` (unwrapped along each route), ``start (R,)`` first sample of
    each route, ``count (R,)`` samples, ``stop_s (R,)`` arc length of the stop line (inf: none),
    ``road (R,)`` which road's light governs it (-1: none).
    """

    xy: np.ndarray
    heading: np.ndarray
    start: np.ndarray
    count: np.ndarray
    stop_s: np.ndarray
    road: np.ndarray
    step: float

    def length(self, r: np.ndarray) -> np.ndarray:
        return (self.count[r] - 1) * self.step

    def at(self, r: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Position ``(N, 2)`` and heading ``(N,)`` at arc length ``s`` on routes ``r``."""
        u = np.clip(s / self.step, 0.0, self.count[r] - 1.000001)
        i = np.floor(u).astype(np.int64)
        f = u - i
        k = self.start[r] + i
        xy = self.xy[k] * (1 - f)[:, None] + self.xy[k + 1] * f[:, None]
        heading = self.heading[k] * (1 - f) + self.heading[k + 1] * f
        return xy, heading


def _resample(points: np.ndarray, step: float) -> tuple[np.ndarray, np.ndarray]:
    """A dense polyline ``(P, 2)`` resampled every ``step`` metres of arc length."""
    seg = np.hypot(*np.diff(points, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    grid = np.arange(0.0, s[-1] + 1e-9, step)
    xy = np.stack([np.interp(grid, s, points[:, 0]), np.interp(grid, s, points[:, 1])], axis=1)
    d = np.gradient(xy, axis=0)
    heading = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    return xy, heading


def _pack(routes: list[tuple[np.ndarray, float, int]], step: float) -> _Routes:
    """Pack ``[(dense_points, stop_s, road), ...]`` into one :class:`_Routes`."""
    xys, headings, counts = [], [], []
    for points, _, _ in routes:
        xy, heading = _resample(points, step)
        xys.append(xy)
        headings.append(heading)
        counts.append(len(xy))
    count = np.asarray(counts, dtype=np.int64)
    return _Routes(
        xy=np.concatenate(xys), heading=np.concatenate(headings),
        start=np.concatenate([[0], np.cumsum(count)[:-1]]), count=count,
        stop_s=np.asarray([r[1] for r in routes], dtype=np.float64),
        road=np.asarray([r[2] for r in routes], dtype=np.int64), step=step,
    )


def _centre_line(length: float, arcs: list[tuple[float, ...]], step: float) -> np.ndarray:
    """Dense centre line from ``(0, 0)`` heading ``+X``: straight except ``arcs`` of
    ``(s_begin, s_end, curvature)``. Returns ``(P, 3)``: ``X, Y, heading``."""
    s = np.arange(0.0, length + step, step / 2)
    kappa = np.zeros_like(s)
    for begin, end, k in arcs:
        kappa[(s >= begin) & (s < end)] = k
    heading = np.concatenate([[0.0], np.cumsum(kappa[:-1] * np.diff(s))])  # theta' = kappa
    ds = np.diff(s, prepend=0.0)
    x = np.cumsum(np.cos(heading) * ds)
    y = np.cumsum(np.sin(heading) * ds)
    return np.stack([x, y, heading], axis=1)


def _offset(line: np.ndarray, offset: float) -> np.ndarray:
    """The curve at ``offset`` metres to the left of ``line (P, 3)`` -> ``(P, 2)``."""
    normal = np.stack([-np.sin(line[:, 2]), np.cos(line[:, 2])], axis=1)
    return line[:, :2] + offset * normal


@dataclass(frozen=True)
class _Layout:
    routes: _Routes
    lane_of_route: np.ndarray  # (R,) approach lane id (vehicles are placed per lane)
    place_until: np.ndarray  # (R,) vehicles are placed on s <= place_until
    direction: np.ndarray  # (R,) travel-direction id (same id: same road, same direction)
    lane_index: np.ndarray  # (R,) 0 = rightmost lane of its direction
    turning: np.ndarray  # (R,) bool
    sides: list[np.ndarray]  # road-side lines (P, 3) along which cars park / clutter stands
    side_sign: list[float]  # +1 left side of the line, -1 right side
    ego_s: tuple[float, ...]  # arc-length range for the ego's start
    speed_limit: float


def _road_layout(rng: np.random.Generator, scene: SceneConfig, length: float, curved: bool,
                 lanes: int, ego_s: tuple[float, ...], speed: float) -> _Layout:
    road = scene.road
    step = road.sample_step
    arcs = []
    if curved:
        radius = rng.uniform(*road.curve_radius)
        angle = math.radians(rng.uniform(*road.curve_angle_deg))
        sign = rng.choice([-1.0, 1.0])
        begin = ego_s[0] + rng.uniform(-100.0, 150.0)  # seen by the ego at some point
        arcs.append((begin, begin + angle * radius, sign / radius))
        if rng.random() < road.s_curve_prob:
            gap = rng.uniform(20.0, 80.0)
            begin2 = begin + angle * radius + gap
            arcs.append((begin2, begin2 + angle * radius, -sign / radius))
    line = _centre_line(length, arcs, step)
    w = road.lane_width
    routes, lane_id, direction, lane_index = [], [], [], []
    for i in range(lanes):
        routes.append((_offset(line, -(i + 0.5) * w), math.inf, -1))
        direction.append(0)
        lane_index.append(i)
        routes.append((_offset(line, (i + 0.5) * w)[::-1], math.inf, -1))
        direction.append(1)
        lane_index.append(i)
    lane_id = list(range(len(routes)))
    packed = _pack(routes, step)
    return _Layout(
        routes=packed, lane_of_route=np.asarray(lane_id), place_until=packed.length(
            np.arange(len(routes))),
        direction=np.asarray(direction), lane_index=np.asarray(lane_index),
        turning=np.zeros(len(routes), dtype=bool),
        sides=[np.column_stack([_offset(line, -lanes * w), line[:, 2]]),
               np.column_stack([_offset(line, lanes * w), line[:, 2]])],
        side_sign=[-1.0, 1.0], ego_s=ego_s, speed_limit=speed,
    )


def _bezier(p0, d0, p3, d3, n: int = 80) -> np.ndarray:
    """Cubic Bezier from ``p0`` heading ``d0`` to ``p3`` heading ``d3`` (``(n, 2)``)."""
    k = 0.5523 * np.hypot(*(p3 - p0)) / math.sqrt(2.0)  # quarter circle approximation
    p1, p2 = p0 + k * d0, p3 - k * d3
    t = np.linspace(0.0, 1.0, n)[:, None]
    return (1 - t) ** 3 * p0 + 3 * (1 - t) ** 2 * t * p1 + 3 * (1 - t) * t ** 2 * p2 + t ** 3 * p3


def _intersection_layout(rng: np.random.Generator, scene: SceneConfig, arm: float, lanes: int,
                         ego_s: tuple[float, ...], speed: float) -> _Layout:
    road = scene.road
    w = road.lane_width
    box = lanes * w + road.intersection_margin  # stop lines at distance `box` from the centre
    step = road.sample_step
    t = np.arange(-arm, arm + step, step / 2)
    angles = (0.0, math.pi, math.pi / 2, -math.pi / 2)  # travel directions of the four arms

    def frame(phi):
        d = np.array([math.cos(phi), math.sin(phi)])
        return d, np.array([d[1], -d[0]])  # direction, right

    routes, lane_id, place_until, direction, lane_index, turning = [], [], [], [], [], []
    for a, phi in enumerate(angles):
        d, right = frame(phi)
        road_id = a // 2
        for i in range(lanes):
            off = (i + 0.5) * w * right
            lane = len(set(lane_id))
            straight = t[:, None] * d + off
            routes.append((straight, arm - box, road_id))
            lane_id.append(lane)
            place_until.append(2 * arm)
            direction.append(a)
            lane_index.append(i)
            turning.append(False)
            turns = []
            if i == 0:
                turns.append(phi - math.pi / 2)  # right turn from the rightmost lane
            if i == lanes - 1:
                turns.append(phi + math.pi / 2)  # left turn from the leftmost lane
            for phi2 in turns:
                d2, right2 = frame(phi2)
                p0 = -box * d + off
                p3 = box * d2 + (i + 0.5) * w * right2
                approach = t[t <= -box][:, None] * d + off
                leave = t[t >= box][:, None] * d2 + (i + 0.5) * w * right2
                points = np.concatenate([approach, _bezier(p0, d, p3, d2)[1:-1], leave])
                routes.append((points, arm - box, road_id))
                lane_id.append(lane)
                place_until.append(arm - box)
                direction.append(a)
                lane_index.append(i)
                turning.append(True)
    sides = []
    side_sign = []
    for phi in (0.0, math.pi / 2):
        d, right = frame(phi)
        for sgn in (-1.0, 1.0):
            for part in (t[t < -box - 8.0], t[t > box + 8.0]):
                xy = part[:, None] * d + sgn * lanes * w * (-right)
                sides.append(np.column_stack([xy, np.full(len(part), phi)]))
                side_sign.append(sgn)
    packed = _pack(routes, step)
    return _Layout(
        routes=packed, lane_of_route=np.asarray(lane_id), place_until=np.asarray(place_until),
        direction=np.asarray(direction), lane_index=np.asarray(lane_index),
        turning=np.asarray(turning), sides=sides, side_sign=side_sign, ego_s=ego_s,
        speed_limit=speed,
    )


def _make_layout(rng: np.random.Generator, scene: SceneConfig, sensor_range: float) -> tuple[
        str, _Layout]:
    road, traffic = scene.road, scene.traffic
    weights = np.asarray(road.layout_weights, dtype=np.float64)
    layout = LAYOUTS[int(rng.choice(len(LAYOUTS), p=weights / weights.sum()))]
    lanes = int(rng.integers(road.lanes_per_direction[0], road.lanes_per_direction[1] + 1))
    duration = scene.frames * scene.dt + traffic.warmup
    if layout == "intersection":
        speed = rng.uniform(*traffic.intersection_speed_limit)
        travel = speed * (1 + 3 * traffic.speed_spread) * duration
        arm = travel + 2 * sensor_range + 100.0
        box = lanes * road.lane_width + road.intersection_margin
        stop = arm - box
        ego_s = (max(stop - 80.0, 0.0), max(stop - 10.0, 0.0))
        return layout, _intersection_layout(rng, scene, arm, lanes, ego_s, speed)
    speed = rng.uniform(*traffic.speed_limit)
    travel = speed * (1 + 3 * traffic.speed_spread) * duration
    margin = 2 * sensor_range + 100.0
    length = 2 * travel + 2 * margin
    ego_s = (margin + travel * 0.5, margin + travel * 0.5 + 50.0)
    return layout, _road_layout(rng, scene, length, layout == "curve", lanes, ego_s, speed)
