"""Configuration of the synthetic world: roads, traffic, vehicle sizes and one sequence's scene.

Frozen dataclasses validated at construction (the ``_check_*`` helpers are shared with the
sensor configuration). The simulation that reads them is :mod:`trackenv.data.synthetic_world`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

__all__ = [
    "LAYOUTS",
    "SizeClass",
    "RoadConfig",
    "TrafficConfig",
    "SceneConfig",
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
    """Traffic: densities, speeds, the IDM car-following model, lights and vehicle sizes; and
    two manoeuvre options, both off by default: ``turn_lateral_accel`` (drivers slow down for
    bends and turns, keeping ``v^2 curvature <= turn_lateral_accel``, braking at
    ``comfort_decel`` ahead of them and accelerating out by the IDM) and
    ``hard_brake_fraction`` (that share of the moving traffic brakes hard once, at a time drawn
    within the recorded frames, ``hard_brake_decel`` for ``hard_brake_duration``, then drives
    on by the IDM; followers near the CAVs react by the IDM)."""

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
    # manoeuvres (off by default: the default scenario draws exactly what it always drew)
    turn_lateral_accel: float = 0.0  # m/s^2: slow for bends to v <= sqrt(a / curvature); 0 off
    hard_brake_fraction: float = 0.0  # share of the moving vehicles (not CAVs) that brake hard
    hard_brake_decel: tuple[float, ...] = (4.0, 7.0)  # m/s^2, drawn per braking vehicle
    hard_brake_duration: tuple[float, ...] = (1.0, 3.0)  # s, drawn per braking vehicle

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
        if not (math.isfinite(self.turn_lateral_accel) and self.turn_lateral_accel >= 0):
            raise ValueError(f"turn_lateral_accel must be >= 0, got {self.turn_lateral_accel}")
        _check_unit("hard_brake_fraction", self.hard_brake_fraction)
        _check_range("hard_brake_decel", self.hard_brake_decel, strict=True)
        _check_range("hard_brake_duration", self.hard_brake_duration, strict=True)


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
