"""World simulation of the synthetic scenarios: road layouts, traffic, parked cars, CAVs.

Pure numpy, seeded by the ``np.random.Generator`` passed in. The world frame is a ground plane
``(X, Y)`` in metres with yaw measured counter-clockwise from ``+X`` (so heading
``(cos yaw, sin yaw)``); heights are ``Z`` up, the ground a plane ``Z = g . (X, Y)``.

Layouts (one per sequence, drawn with ``RoadConfig.layout_weights``):

| layout | roads | what happens |
|---|---|---|
| ``straight`` | one two-way road, ``n`` lanes per direction | car following, oncoming traffic |
| ``curve`` | the same road with one or two arcs of radius ``R`` | turning with the road |
| ``intersection`` | two crossing two-way roads with traffic lights | queues, stops, starts, turns |

Moving vehicles follow routes (lane centre lines sampled every ``sample_step`` metres) with the
Intelligent Driver Model ``a = a_max (1 - (v / v0)^4 - (s* / gap)^2)``,
``s* = s0 + v T + v (v - v_lead) / (2 sqrt(a_max b))``; the leader is the nearest vehicle ahead
that is in the follower's lane seen from both vehicles. Red lights act as a standing leader at the
stop line for vehicles that can still stop with ``max_brake``. Parked vehicles stand beside the
outer lanes; static clutter (bushes, poles) stands further out: the sensors may mistake it for a
car, it is never labelled and does not occlude. CAVs are ordinary moving vehicles whose indices
are listed in :attr:`World.cav` (``cav[0]`` is the receiver, the ego).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "LAYOUTS",
    "SizeClass",
    "RoadConfig",
    "TrafficConfig",
    "SceneConfig",
    "World",
    "simulate_world",
    "ground_height",
    "wrap_angle",
]

LAYOUTS = ("straight", "curve", "intersection")

_DEFAULT_SIZES = (
    # weight, length, width, height (uniform ranges, metres): sedan, SUV, van / pickup, truck / bus
    (0.45, (4.2, 4.9), (1.78, 1.95), (1.42, 1.62)),
    (0.35, (4.5, 5.1), (1.88, 2.10), (1.65, 1.95)),
    (0.15, (5.0, 6.0), (1.95, 2.20), (1.90, 2.40)),
    (0.05, (8.0, 12.0), (2.40, 2.60), (2.90, 3.50)),
)


def _check_range(name: str, pair: tuple[float, ...], *, lo: float = 0.0,
                 strict: bool = False) -> None:
    ok = len(pair) == 2 and all(map(math.isfinite, pair)) and pair[0] <= pair[1]
    ok = ok and (pair[0] > lo if strict else pair[0] >= lo)
    if not ok:
        bound = ">" if strict else ">="
        raise ValueError(f"{name} must be (lo, hi) with {bound} {lo} and lo <= hi, got {pair}")


def _check_positive(name: str, value: float) -> None:
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be > 0, got {value}")


def _check_unit(name: str, value: float, *, open_right: bool = False) -> None:
    if not (0.0 <= value < 1.0 if open_right else 0.0 <= value <= 1.0):
        raise ValueError(f"{name} must be in [0, 1{')' if open_right else ']'}, got {value}")


@dataclass(frozen=True)
class SizeClass:
    """A vehicle class: its share of the traffic and uniform ranges of its dimensions (m)."""

    weight: float
    length: tuple[float, ...]
    width: tuple[float, ...]
    height: tuple[float, ...]

    def __post_init__(self):
        if not (math.isfinite(self.weight) and self.weight >= 0):
            raise ValueError(f"weight must be >= 0, got {self.weight}")
        for name in ("length", "width", "height"):
            _check_range(name, getattr(self, name), strict=True)


@dataclass(frozen=True)
class RoadConfig:
    """Road geometry. Ranges ``(lo, hi)`` are drawn uniformly once per sequence."""

    layout_weights: tuple[float, ...] = (0.35, 0.30, 0.35)  # straight, curve, crossing
    lanes_per_direction: tuple[int, ...] = (1, 3)
    lane_width: float = 3.5
    curve_radius: tuple[float, ...] = (90.0, 300.0)
    curve_angle_deg: tuple[float, ...] = (30.0, 90.0)
    s_curve_prob: float = 0.4  # a second arc turning the other way
    parking_offset: float = 1.6  # parked car centre beyond the outer lane edge
    clutter_offset: tuple[float, ...] = (3.0, 9.0)  # beyond the outer lane edge
    intersection_margin: float = 4.0  # stop line beyond the crossing road's outer edge
    grade_max: float = 0.02  # ground slope |g|
    sample_step: float = 0.5

    def __post_init__(self):
        w = self.layout_weights
        if len(w) != len(LAYOUTS) or min(w) < 0 or not sum(w) > 0:
            raise ValueError(f"layout_weights must be {len(LAYOUTS)} values >= 0 with a positive "
                             f"sum (straight, curve, intersection), got {w}")
        lanes = self.lanes_per_direction
        if not (len(lanes) == 2 and 1 <= lanes[0] <= lanes[1]):
            raise ValueError(f"lanes_per_direction must be (lo, hi) with 1 <= lo <= hi, got "
                             f"{self.lanes_per_direction}")
        _check_positive("lane_width", self.lane_width)
        _check_range("curve_radius", self.curve_radius, strict=True)
        _check_range("curve_angle_deg", self.curve_angle_deg, strict=True)
        if self.curve_angle_deg[1] > 120.0:
            raise ValueError(f"curve_angle_deg must be <= 120, got {self.curve_angle_deg}")
        _check_unit("s_curve_prob", self.s_curve_prob)
        _check_positive("parking_offset", self.parking_offset)
        _check_range("clutter_offset", self.clutter_offset)
        _check_positive("intersection_margin", self.intersection_margin)
        if not (0.0 <= self.grade_max <= 0.1):
            raise ValueError(f"grade_max must be in [0, 0.1], got {self.grade_max}")
        _check_positive("sample_step", self.sample_step)


@dataclass(frozen=True)
class TrafficConfig:
    """Traffic: densities, speeds, the IDM car-following model, lights and vehicle sizes."""

    density: tuple[float, ...] = (10.0, 30.0)  # moving vehicles per km per lane
    parked_density: tuple[float, ...] = (0.0, 50.0)  # parked vehicles per km per road side
    clutter_density: tuple[float, ...] = (5.0, 25.0)  # clutter objects per km per road side
    speed_limit: tuple[float, ...] = (10.0, 22.0)  # m/s on straight and curved roads
    intersection_speed_limit: tuple[float, ...] = (8.0, 14.0)  # m/s
    speed_spread: float = 0.1  # relative std of the desired speeds
    max_accel: float = 1.5  # IDM a_max (m/s^2)
    comfort_decel: float = 2.0  # IDM b (m/s^2)
    max_brake: float = 4.0  # a red light is obeyed if v^2 / (2 gap) <= max_brake
    time_headway: float = 1.4  # IDM T (s)
    min_gap: float = 2.0  # IDM s0 (m)
    lane_tolerance: float = 1.6  # |lateral offset| of a leader, seen from both vehicles (m)
    interaction_margin: float = 150.0  # car following within sensor range + this of a CAV
    light_cycle: tuple[float, ...] = (24.0, 40.0)  # s, split evenly between the two roads
    all_red: float = 2.0  # s at the end of each green phase
    turn_fraction: float = 0.35  # share of approaching vehicles on turning routes
    wobble_std: float = 0.12  # lateral offset from the lane centre (m)
    wobble_corr: float = 0.99  # its per-frame AR(1) correlation
    parked_flip_prob: float = 0.2  # parked against the direction of its side
    warmup: float = 4.0  # seconds simulated before the first frame
    sizes: tuple[SizeClass, ...] = tuple(SizeClass(*s) for s in _DEFAULT_SIZES)

    def __post_init__(self):
        _check_range("density", self.density, strict=True)
        _check_range("parked_density", self.parked_density)
        _check_range("clutter_density", self.clutter_density)
        _check_range("speed_limit", self.speed_limit, strict=True)
        _check_range("intersection_speed_limit", self.intersection_speed_limit, strict=True)
        if not (0.0 <= self.speed_spread < 0.5):
            raise ValueError(f"speed_spread must be in [0, 0.5), got {self.speed_spread}")
        for name in ("max_accel", "comfort_decel", "max_brake", "time_headway", "min_gap",
                     "lane_tolerance", "interaction_margin"):
            _check_positive(name, getattr(self, name))
        _check_range("light_cycle", self.light_cycle, strict=True)
        if not (0.0 <= self.all_red < self.light_cycle[0] / 2):
            raise ValueError(f"all_red must be in [0, light_cycle[0] / 2), got {self.all_red}")
        _check_unit("turn_fraction", self.turn_fraction)
        if not (math.isfinite(self.wobble_std) and self.wobble_std >= 0):
            raise ValueError(f"wobble_std must be >= 0, got {self.wobble_std}")
        _check_unit("wobble_corr", self.wobble_corr, open_right=True)
        _check_unit("parked_flip_prob", self.parked_flip_prob)
        if not (math.isfinite(self.warmup) and self.warmup >= 0):
            raise ValueError(f"warmup must be >= 0, got {self.warmup}")
        if not self.sizes or not sum(s.weight for s in self.sizes) > 0:
            raise ValueError("sizes must hold at least one SizeClass with a positive weight")


@dataclass(frozen=True)
class SceneConfig:
    """One sequence: length, CAVs, label area, roads and traffic."""

    frames: int = 150
    dt: float = 0.1  # s between frames (10 Hz)
    num_cavs: int = 2
    cav_size: tuple[float, ...] = (4.9, 1.9, 1.55)  # l, w, h of every CAV
    cav_gap: tuple[float, ...] = (12.0, 60.0)  # distance of CAV c >= 1 from the ego (m)
    cav_same_lane_prob: float = 0.5  # else an adjacent lane of the same direction
    cav_crossing_prob: float = 0.3  # intersections: CAV c >= 1 approaches on the crossing road
    ego_turn_prob: float = 0.5  # intersections: the ego turns (CAVs in its lane follow it)
    sensor_height: float = 1.9  # LiDAR above the ground (m); the frame origin
    area: tuple[float, ...] = (100.0, 40.0)  # labelled: |x| <= area[0], |z| <= area[1] (ego)
    road: RoadConfig = field(default_factory=RoadConfig)
    traffic: TrafficConfig = field(default_factory=TrafficConfig)

    def __post_init__(self):
        if self.frames < 1:
            raise ValueError(f"frames must be >= 1, got {self.frames}")
        _check_positive("dt", self.dt)
        if self.num_cavs < 1:
            raise ValueError(f"num_cavs must be >= 1, got {self.num_cavs}")
        if len(self.cav_size) != 3 or min(self.cav_size) <= 0:
            raise ValueError(f"cav_size must be (l, w, h) > 0, got {self.cav_size}")
        _check_range("cav_gap", self.cav_gap, lo=self.cav_size[0], strict=True)
        _check_unit("cav_same_lane_prob", self.cav_same_lane_prob)
        _check_unit("cav_crossing_prob", self.cav_crossing_prob)
        _check_unit("ego_turn_prob", self.ego_turn_prob)
        _check_positive("sensor_height", self.sensor_height)
        if len(self.area) != 2 or min(self.area) <= 0:
            raise ValueError(f"area must be (x_max, z_max) > 0, got {self.area}")


@dataclass(frozen=True)
class World:
    """Ground truth of one simulated sequence, ``T`` frames, ``V`` vehicles, ``K`` clutter objects.

    Fields: ``xy (T, V, 2)`` centres, ``yaw (T, V)``, ``active (T, V)`` bool (a vehicle that has
    left its route is inactive), ``dims (V, 3)`` ``(l, w, h)``, ``parked (V,)`` bool,
    ``cav (C,)`` vehicle indices of the CAVs (``cav[0]`` the ego), ``clutter_xy (K, 2)``,
    ``clutter_yaw (K,)``, ``clutter_dims (K, 3)``, ``grade (2,)`` (ground ``Z = grade . (X, Y)``),
    ``layout`` one of :data:`LAYOUTS`.
    """

    xy: np.ndarray
    yaw: np.ndarray
    active: np.ndarray
    dims: np.ndarray
    parked: np.ndarray
    cav: np.ndarray
    clutter_xy: np.ndarray
    clutter_yaw: np.ndarray
    clutter_dims: np.ndarray
    grade: np.ndarray
    layout: str

    @property
    def num_frames(self) -> int:
        return int(self.xy.shape[0])

    @property
    def num_vehicles(self) -> int:
        return int(self.xy.shape[1])


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Angles wrapped to ``[-pi, pi)``: ``a - 2 pi floor((a + pi) / 2 pi)``."""
    return a - 2.0 * np.pi * np.floor((a + np.pi) / (2.0 * np.pi))


def ground_height(grade: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Ground height ``Z = grade . (X, Y)`` at ``xy (..., 2)`` -> ``(...)``."""
    return xy[..., 0] * grade[0] + xy[..., 1] * grade[1]


# ----------------------------------------------------------------------------------------------
# Routes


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


# ----------------------------------------------------------------------------------------------
# Vehicles


def _draw_sizes(rng: np.random.Generator, sizes: tuple[SizeClass, ...], n: int) -> np.ndarray:
    """``(n, 3)`` dimensions ``(l, w, h)`` drawn from the size classes."""
    weights = np.asarray([c.weight for c in sizes], dtype=np.float64)
    cls = rng.choice(len(sizes), size=n, p=weights / weights.sum())
    lo = np.asarray([[c.length[0], c.width[0], c.height[0]] for c in sizes])[cls]
    hi = np.asarray([[c.length[1], c.width[1], c.height[1]] for c in sizes])[cls]
    return lo + (hi - lo) * rng.random((n, 3))


def _spaced(rng: np.random.Generator, length: float, per_km: float, min_spacing: float
            ) -> np.ndarray:
    """Positions on ``[0, length]`` of a renewal process: spacing ``min + Exp(1000/per_km)``."""
    if per_km <= 0 or length <= 0:
        return np.zeros(0)
    mean_gap = max(1000.0 / per_km - min_spacing, 1.0)
    n = int(length / min_spacing) + 1
    s = rng.uniform(0.0, min_spacing) + np.cumsum(min_spacing + rng.exponential(mean_gap, n))
    return s[s < length]


def _place_traffic(rng: np.random.Generator, scene: SceneConfig, lay: _Layout, density: float
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Initial route ``(V,)`` and arc length ``(V,)`` of the moving traffic."""
    traffic = scene.traffic
    routes, offsets = [], []
    min_spacing = traffic.min_gap + 7.0
    for lane in np.unique(lay.lane_of_route):
        members = np.flatnonzero(lay.lane_of_route == lane)
        straight = members[~lay.turning[members]]
        turns = members[lay.turning[members]]
        s = _spaced(rng, float(lay.place_until[straight[0]]), density, min_spacing)
        route = np.full(len(s), straight[0])
        if len(turns):
            approach = s <= lay.place_until[turns[0]]
            pick = approach & (rng.random(len(s)) < traffic.turn_fraction)
            route[pick] = turns[rng.integers(0, len(turns), int(pick.sum()))]
        routes.append(route)
        offsets.append(s)
    return np.concatenate(routes).astype(np.int64), np.concatenate(offsets)


def _choose_cavs(rng: np.random.Generator, scene: SceneConfig, lay: _Layout, route: np.ndarray,
                 s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Insert the CAVs: returns the new ``route``, ``s`` and the CAV indices ``(C,)``.

    The ego starts in ``lay.ego_s`` on a random route (a turning one with ``ego_turn_prob``);
    every other CAV drives ``cav_gap``
    metres ahead or behind, in the ego's lane or an adjacent one (at intersections possibly on the
    crossing road). Traffic within ``min_gap + length`` of a CAV is removed.
    """
    straight = np.flatnonzero(~lay.turning)
    turns = np.flatnonzero(lay.turning)
    if len(turns) and rng.random() < scene.ego_turn_prob:
        ego_route = int(rng.choice(turns))
    else:
        ego_route = int(rng.choice(straight))
    cav_route = [ego_route]
    cav_s = [rng.uniform(*lay.ego_s)]
    for _ in range(1, scene.num_cavs):
        gap = rng.uniform(*scene.cav_gap) * rng.choice([-1.0, 1.0])
        same_dir = straight[lay.direction[straight] == lay.direction[ego_route]]
        crossing = straight[lay.direction[straight] // 2 != lay.direction[ego_route] // 2]
        if len(crossing) and rng.random() < scene.cav_crossing_prob:
            r = int(rng.choice(crossing))
            gap = -abs(gap)
        elif rng.random() < scene.cav_same_lane_prob:
            r = ego_route
        else:
            near = same_dir[np.abs(lay.lane_index[same_dir] - lay.lane_index[ego_route]) == 1]
            r = int(rng.choice(near)) if len(near) else ego_route
        cav_route.append(r)
        cav_s.append(float(np.clip(cav_s[0] + gap, 0.0, lay.routes.length(np.array([r]))[0])))
    cav_route = np.asarray(cav_route, dtype=np.int64)
    cav_s = np.asarray(cav_s)
    # drop traffic too close to a CAV (by initial world position) and CAVs on top of each other
    xy, _ = lay.routes.at(route, s)
    cav_xy, _ = lay.routes.at(cav_route, cav_s)
    clear = scene.traffic.min_gap + 2 * scene.cav_size[0]
    d = np.hypot(*(xy[:, None, :] - cav_xy[None, :, :]).transpose(2, 0, 1))
    keep = (d > clear).all(axis=1)
    route, s = route[keep], s[keep]
    cav = np.arange(len(route), len(route) + scene.num_cavs)
    return np.concatenate([route, cav_route]), np.concatenate([s, cav_s]), cav


def _place_roadside(rng: np.random.Generator, lay: _Layout, per_km: float, offset,
                    min_spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Static objects beside the road: ``xy (N, 2)`` and the heading ``(N,)`` of the traffic on
    that side (right-hand traffic: the side line's heading on its right, reversed on its left)."""
    xys, yaws = [], []
    for line, sign in zip(lay.sides, lay.side_sign, strict=True):
        seg = np.hypot(*np.diff(line[:, :2], axis=0).T)
        arc = np.concatenate([[0.0], np.cumsum(seg)])
        s = _spaced(rng, float(arc[-1]), per_km, min_spacing)
        if not len(s):
            continue
        x = np.interp(s, arc, line[:, 0])
        y = np.interp(s, arc, line[:, 1])
        heading = np.interp(s, arc, line[:, 2])
        off = offset(len(s)) * sign
        normal = np.stack([-np.sin(heading), np.cos(heading)], axis=1)
        xys.append(np.stack([x, y], axis=1) + off[:, None] * normal)
        yaws.append(heading + (math.pi if sign > 0 else 0.0))
    if not xys:
        return np.zeros((0, 2)), np.zeros(0)
    return np.concatenate(xys), np.concatenate(yaws)


def _light_red(time: float, road: np.ndarray, cycle: float, phase: float, all_red: float
               ) -> np.ndarray:
    """Whether road ``road`` (0 or 1; -1: no light) has a red light at ``time``."""
    u = (time + phase) % cycle
    half = cycle / 2
    green0 = u < half - all_red
    green1 = (u >= half) & (u < cycle - all_red)
    return np.where(road == 0, ~green0, np.where(road == 1, ~green1, False))


def _idm_step(traffic: TrafficConfig, xy, heading, v, v0, length, near, gap_stop):
    """IDM acceleration ``(M,)`` of the moving vehicles.

    Vehicles in ``near`` follow their leader among ``near``; the others drive freely.
    ``gap_stop (M,)`` is the free distance to a red stop line (inf where none applies).
    """
    gap_lead = np.full(len(v), np.inf)
    v_lead = np.zeros(len(v))
    k = np.flatnonzero(near)
    if len(k) > 1:
        p, h = xy[k], heading[k]
        c, s_ = np.cos(h), np.sin(h)
        dx = p[None, :, 0] - p[:, None, 0]  # (i, j): j relative to i
        dy = p[None, :, 1] - p[:, None, 1]
        ahead = c[:, None] * dx + s_[:, None] * dy  # along i's heading
        lat_i = -s_[:, None] * dx + c[:, None] * dy  # j's offset across i's heading
        lat_j = s_[None, :] * dx - c[None, :] * dy  # i's offset across j's heading
        tol = traffic.lane_tolerance
        leader = (ahead > 0) & (np.abs(lat_i) < tol) & (np.abs(lat_j) < tol)
        leader &= np.cos(h[None, :] - h[:, None]) > 0.5
        gap = np.where(leader, ahead - 0.5 * (length[k][:, None] + length[k][None, :]), np.inf)
        j = np.argmin(gap, axis=1)
        gap_lead[k] = gap[np.arange(len(k)), j]
        v_lead[k] = np.where(np.isfinite(gap_lead[k]), v[k][j], 0.0)
    use_stop = gap_stop < gap_lead
    gap_lead = np.where(use_stop, gap_stop, gap_lead)
    v_lead = np.where(use_stop, 0.0, v_lead)
    ab = 2.0 * math.sqrt(traffic.max_accel * traffic.comfort_decel)
    # s* = s0 + max(0, v T + v (v - v_lead) / (2 sqrt(a b)))
    s_star = traffic.min_gap + np.maximum(0.0, v * traffic.time_headway + v * (v - v_lead) / ab)
    interaction = np.where(np.isfinite(gap_lead), (s_star / np.maximum(gap_lead, 0.1)) ** 2, 0.0)
    # a = a_max (1 - (v / v0)^4 - (s* / gap)^2)
    return traffic.max_accel * (1.0 - (v / v0) ** 4 - interaction)


def simulate_world(rng: np.random.Generator, scene: SceneConfig, *, sensor_range: float) -> World:
    """Simulate one sequence of ``scene.frames`` frames (after ``traffic.warmup`` seconds).

    ``sensor_range`` sizes the roads so that the CAVs never see a road's end.
    """
    traffic = scene.traffic
    layout, lay = _make_layout(rng, scene, sensor_range)
    routes = lay.routes
    density = rng.uniform(*traffic.density)
    route, s = _place_traffic(rng, scene, lay, density)
    route, s, cav = _choose_cavs(rng, scene, lay, route, s)
    m = len(route)
    dims_moving = _draw_sizes(rng, traffic.sizes, m)
    dims_moving[cav] = scene.cav_size
    v0 = lay.speed_limit * (1.0 + traffic.speed_spread * rng.standard_normal(m))
    v0 = np.maximum(v0, 0.3 * lay.speed_limit)
    v = v0 * rng.uniform(0.6, 1.0, m)
    cycle = rng.uniform(*traffic.light_cycle)
    phase = rng.uniform(0.0, cycle)

    parked_xy, parked_yaw = _place_roadside(
        rng, lay, rng.uniform(*traffic.parked_density),
        lambda n: np.full(n, scene.road.parking_offset), 7.0)
    flip = rng.random(len(parked_yaw)) < traffic.parked_flip_prob
    parked_yaw = parked_yaw + np.pi * flip
    parked_dims = _draw_sizes(rng, traffic.sizes[:3], len(parked_xy))
    clutter_xy, clutter_yaw = _place_roadside(
        rng, lay, rng.uniform(*scene.traffic.clutter_density),
        lambda n: rng.uniform(*scene.road.clutter_offset, n), 5.0)
    clutter_yaw = clutter_yaw + rng.normal(0.0, 0.3, len(clutter_yaw))
    clutter_dims = _draw_sizes(rng, traffic.sizes[:2], len(clutter_xy))

    warm = int(round(traffic.warmup / scene.dt))
    total = warm + scene.frames
    length = dims_moving[:, 0]
    active = np.ones(m, dtype=bool)
    route_len = routes.length(route)
    stop_s = routes.stop_s[route]
    road = routes.road[route]
    lateral = traffic.wobble_std * rng.standard_normal(m)
    innovation = traffic.wobble_std * math.sqrt(1.0 - traffic.wobble_corr ** 2)
    interaction_radius = sensor_range + traffic.interaction_margin
    xy_out = np.zeros((scene.frames, m, 2))
    yaw_out = np.zeros((scene.frames, m))
    active_out = np.zeros((scene.frames, m), dtype=bool)
    for k in range(total):
        centre, heading = routes.at(route, s)
        normal = np.stack([-np.sin(heading), np.cos(heading)], axis=1)
        xy = centre + lateral[:, None] * normal
        if k >= warm:
            xy_out[k - warm] = xy
            yaw_out[k - warm] = heading
            active_out[k - warm] = active
        red = _light_red(k * scene.dt, road, cycle, phase, traffic.all_red)
        gap_stop = stop_s - s - 0.5 * length
        can_stop = v ** 2 <= 2.0 * traffic.max_brake * np.maximum(gap_stop, 1e-3)
        gap_stop = np.where(red & (gap_stop > 0) & can_stop, gap_stop, np.inf)
        # car following only near the CAVs; elsewhere free flow (and the lights)
        near = active & (np.hypot(*(xy[:, None, :] - xy[None, cav, :]).transpose(2, 0, 1))
                         .min(axis=1) < interaction_radius)
        acc = _idm_step(traffic, xy, heading, v, v0, length, near, gap_stop)
        v = np.maximum(v + acc * scene.dt, 0.0)
        s = s + v * scene.dt
        active &= s < route_len
        lateral = traffic.wobble_corr * lateral + innovation * rng.standard_normal(m)

    n_parked = len(parked_xy)
    xy_all = np.concatenate([xy_out, np.broadcast_to(parked_xy, (scene.frames, n_parked, 2))],
                            axis=1)
    yaw_all = np.concatenate([yaw_out, np.broadcast_to(parked_yaw, (scene.frames, n_parked))],
                             axis=1)
    active_all = np.concatenate([active_out, np.ones((scene.frames, n_parked), dtype=bool)],
                                axis=1)
    angle = rng.uniform(0.0, 2 * math.pi)
    grade = rng.uniform(0.0, scene.road.grade_max) * np.array([math.cos(angle), math.sin(angle)])
    return World(
        xy=xy_all, yaw=wrap_angle(yaw_all), active=active_all,
        dims=np.concatenate([dims_moving, parked_dims]),
        parked=np.concatenate([np.zeros(m, dtype=bool), np.ones(n_parked, dtype=bool)]),
        cav=cav, clutter_xy=clutter_xy, clutter_yaw=clutter_yaw, clutter_dims=clutter_dims,
        grade=grade, layout=layout,
    )
