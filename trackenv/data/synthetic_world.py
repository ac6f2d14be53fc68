"""World simulation of the synthetic scenarios: one sequence's ground truth.

Pure numpy, seeded by the ``np.random.Generator`` passed in. The world frame is a ground plane
``(X, Y)`` in metres with yaw measured counter-clockwise from ``+X`` (so heading
``(cos yaw, sin yaw)``); heights are ``Z`` up, the ground a plane ``Z = g . (X, Y)``.

:func:`simulate_world` draws a road layout (:mod:`trackenv.data.synthetic_roads`), places the
traffic, parked cars, static clutter and CAVs and drives the traffic with the Intelligent Driver
Model and traffic lights (:mod:`trackenv.data.synthetic_traffic`). CAVs are ordinary moving
vehicles whose indices are listed in :attr:`World.cav` (``cav[0]`` is the receiver, the ego).
The configuration classes live in :mod:`trackenv.data.synthetic_scene` and are importable from
here too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from trackenv.data.synthetic_roads import _make_layout
from trackenv.data.synthetic_scene import (
    LAYOUTS,
    RoadConfig,
    SceneConfig,
    SizeClass,
    TrafficConfig,
)
from trackenv.data.synthetic_traffic import (
    _bend_speeds,
    _choose_cavs,
    _draw_sizes,
    _hard_brakes,
    _idm_step,
    _light_red,
    _place_roadside,
    _place_traffic,
)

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


@dataclass(frozen=True)
class _Traffic:
    """The moving vehicles at the start of the warm-up, ``M`` of them (CAVs among them)."""

    route: np.ndarray  # (M,) route of each vehicle
    s: np.ndarray  # (M,) arc length along its route (m)
    cav: np.ndarray  # (C,) vehicle indices of the CAVs, the ego first
    dims: np.ndarray  # (M, 3) (l, w, h)
    v0: np.ndarray  # (M,) desired speed (m/s)
    v: np.ndarray  # (M,) initial speed (m/s)
    cycle: float  # traffic-light cycle (s)
    phase: float  # traffic-light phase (s)


def _moving_traffic(rng: np.random.Generator, scene: SceneConfig, lay) -> _Traffic:
    """Place the traffic on the layout ``lay``, choose the CAVs among it, draw sizes, desired
    and initial speeds, and the lights' cycle and phase."""
    traffic = scene.traffic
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
    return _Traffic(route=route, s=s, cav=cav, dims=dims_moving, v0=v0, v=v, cycle=cycle,
                    phase=phase)


def _roadside(rng: np.random.Generator, scene: SceneConfig, lay) -> tuple[np.ndarray, ...]:
    """Parked cars (some facing the other way) and static clutter along the road sides:
    ``(parked_xy, parked_yaw, parked_dims, clutter_xy, clutter_yaw, clutter_dims)``."""
    traffic = scene.traffic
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
    return parked_xy, parked_yaw, parked_dims, clutter_xy, clutter_yaw, clutter_dims


def _drive(rng: np.random.Generator, scene: SceneConfig, lay, moving: _Traffic,
           sensor_range: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Drive the traffic through the warm-up and the ``scene.frames`` recorded frames: lights,
    the Intelligent Driver Model near the CAVs (free flow elsewhere), a lateral AR(1) wobble.
    Returns ``xy (T, M, 2)``, ``yaw (T, M)`` and ``active (T, M)`` of the recorded frames."""
    traffic, routes = scene.traffic, lay.routes
    route, s, v, v0, cav = moving.route, moving.s, moving.v, moving.v0, moving.cav
    m = len(route)
    warm = int(round(traffic.warmup / scene.dt))
    total = warm + scene.frames
    length = moving.dims[:, 0]
    active = np.ones(m, dtype=bool)
    route_len = routes.length(route)
    stop_s = routes.stop_s[route]
    road = routes.road[route]
    lateral = traffic.wobble_std * rng.standard_normal(m)
    innovation = traffic.wobble_std * math.sqrt(1.0 - traffic.wobble_corr ** 2)
    interaction_radius = sensor_range + traffic.interaction_margin
    manoeuvres = _manoeuvres(rng, scene, lay, moving, (warm, total))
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
        red = _light_red(k * scene.dt, road, moving.cycle, moving.phase, traffic.all_red)
        gap_stop = stop_s - s - 0.5 * length
        can_stop = v ** 2 <= 2.0 * traffic.max_brake * np.maximum(gap_stop, 1e-3)
        gap_stop = np.where(red & (gap_stop > 0) & can_stop, gap_stop, np.inf)
        # car following only near the CAVs; elsewhere free flow (and the lights)
        near = active & (np.hypot(*(xy[:, None, :] - xy[None, cav, :]).transpose(2, 0, 1))
                         .min(axis=1) < interaction_radius)
        acc = _idm_step(traffic, xy, heading, v, v0, length, near, gap_stop)
        if manoeuvres is not None:
            acc = _manoeuvre_accel(manoeuvres, acc, route, s, v, k)
        v = np.maximum(v + acc * scene.dt, 0.0)
        s = s + v * scene.dt
        active &= s < route_len
        lateral = traffic.wobble_corr * lateral + innovation * rng.standard_normal(m)
    return xy_out, yaw_out, active_out


def _manoeuvres(rng: np.random.Generator, scene: SceneConfig, lay, moving: _Traffic,
                steps: tuple[int, int]) -> dict | None:
    """The manoeuvre options' data (None when both are off: nothing is drawn): the allowed
    speed per route sample (bends) and the hard-braking events."""
    traffic = scene.traffic
    if traffic.turn_lateral_accel <= 0 and traffic.hard_brake_fraction <= 0:
        return None
    out = {"routes": lay.routes, "bend": None, "brake": None}
    if traffic.turn_lateral_accel > 0:
        out["bend"] = _bend_speeds(lay.routes, traffic.turn_lateral_accel, traffic.comfort_decel)
    if traffic.hard_brake_fraction > 0:
        out["brake"] = _hard_brakes(rng, traffic, len(moving.route), moving.cav, steps, scene.dt)
    out["max_brake"] = traffic.max_brake
    return out


def _manoeuvre_accel(manoeuvres: dict, acc: np.ndarray, route: np.ndarray, s: np.ndarray,
                     v: np.ndarray, step: int) -> np.ndarray:
    """The IDM accelerations ``acc (M,)`` limited by the bends ahead (``(v_allowed - v) /
    0.5 s``, at most ``max_brake``) and replaced by the hard brakes under way at ``step``."""
    routes = manoeuvres["routes"]
    if manoeuvres["bend"] is not None:
        i = np.clip(np.floor(s / routes.step).astype(np.int64), 0, routes.count[route] - 1)
        allowed = manoeuvres["bend"][routes.start[route] + i]
        acc = np.minimum(acc, np.maximum((allowed - v) / 0.5, -manoeuvres["max_brake"]))
    if manoeuvres["brake"] is not None:
        first, last, decel = manoeuvres["brake"]
        braking = (first >= 0) & (step >= first) & (step < last)
        acc = np.where(braking, np.minimum(acc, -decel), acc)
    return acc


def simulate_world(rng: np.random.Generator, scene: SceneConfig, *, sensor_range: float) -> World:
    """Simulate one sequence of ``scene.frames`` frames (after ``traffic.warmup`` seconds).

    ``sensor_range`` sizes the roads so that the CAVs never see a road's end.
    """
    layout, lay = _make_layout(rng, scene, sensor_range)
    moving = _moving_traffic(rng, scene, lay)
    parked_xy, parked_yaw, parked_dims, clutter_xy, clutter_yaw, clutter_dims = _roadside(
        rng, scene, lay)
    xy_out, yaw_out, active_out = _drive(rng, scene, lay, moving, sensor_range)
    m, n_parked = len(moving.route), len(parked_xy)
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
        dims=np.concatenate([moving.dims, parked_dims]),
        parked=np.concatenate([np.zeros(m, dtype=bool), np.ones(n_parked, dtype=bool)]),
        cav=moving.cav, clutter_xy=clutter_xy, clutter_yaw=clutter_yaw,
        clutter_dims=clutter_dims, grade=grade, layout=layout,
    )
