"""Traffic of the synthetic world: vehicle sizes, placement, CAVs, traffic lights, the IDM.

Moving vehicles follow routes (:mod:`trackenv.data.synthetic_roads`) with the Intelligent Driver
Model ``a = a_max (1 - (v / v0)^4 - (s* / gap)^2)``,
``s* = s0 + v T + v (v - v_lead) / (2 sqrt(a_max b))``; the leader is the nearest vehicle ahead
that is in the follower's lane seen from both vehicles. Red lights act as a standing leader at the
stop line for vehicles that can still stop with ``max_brake``. Parked vehicles stand beside the
outer lanes; static clutter (bushes, poles) stands further out: the sensors may mistake it for a
car, it is never labelled and does not occlude.
"""

from __future__ import annotations

import math

import numpy as np

from trackenv.data.synthetic_roads import _Layout
from trackenv.data.synthetic_scene import SceneConfig, SizeClass, TrafficConfig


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


def _bend_speeds(routes, lateral_accel: float, decel: float) -> np.ndarray:
    """``(P,)`` the speed allowed at each route sample when drivers keep the lateral
    acceleration ``v^2 k <= lateral_accel`` (``k = |d heading / ds|``) and brake at ``decel``
    ahead of a bend: ``v(s)^2 = min over s' >= s of (lateral_accel / k(s') + 2 decel (s' - s))``
    along each route."""
    out = np.empty(len(routes.heading))
    for start, count in zip(routes.start, routes.count, strict=True):
        heading = routes.heading[start:start + count]
        k = np.abs(np.gradient(heading, routes.step)) if count > 1 else np.zeros(count)
        v2 = lateral_accel / np.maximum(k, 1e-9)
        s = np.arange(count) * routes.step
        reach = np.minimum.accumulate((v2 + 2.0 * decel * s)[::-1])[::-1] - 2.0 * decel * s
        out[start:start + count] = np.sqrt(np.maximum(reach, 0.0))
    return out


def _hard_brakes(rng: np.random.Generator, traffic: TrafficConfig, m: int, cav: np.ndarray,
                 steps: tuple[int, int], dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Hard-braking events of the ``m`` moving vehicles (CAVs never): ``(first, last, decel)``
    ``(m,)`` simulation steps and deceleration (m/s^2); ``first = -1`` where a vehicle does not
    brake. ``steps = (warm, total)``: events start within the recorded steps."""
    brakes = rng.random(m) < traffic.hard_brake_fraction
    brakes[cav] = False
    start = rng.integers(steps[0], steps[1], m)
    length = np.ceil(rng.uniform(*traffic.hard_brake_duration, m) / dt).astype(np.int64)
    decel = rng.uniform(*traffic.hard_brake_decel, m)
    return np.where(brakes, start, -1), start + length, decel
