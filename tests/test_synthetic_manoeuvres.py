"""The synthetic ``manoeuvres`` scenario: traffic slowing for bends and braking hard; seeded,
and off by default (the default scenario stays byte for byte, tests/test_synthetic.py)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from trackenv.data.synthetic import SynthConfig, generate
from trackenv.data.synthetic_roads import _pack
from trackenv.data.synthetic_scene import TrafficConfig
from trackenv.data.synthetic_traffic import _bend_speeds
from trackenv.data.synthetic_world import simulate_world


def test_options_are_off_by_default_and_the_named_scenarios():
    traffic = TrafficConfig()
    assert traffic.turn_lateral_accel == 0 and traffic.hard_brake_fraction == 0
    assert SynthConfig.default() == SynthConfig()
    scene = SynthConfig.default(scenario="manoeuvres").scene
    assert scene.traffic.turn_lateral_accel == 3.0 and scene.traffic.hard_brake_fraction == 0.25
    with pytest.raises(ValueError, match="scenario must be one of"):
        SynthConfig.default(scenario="rally")
    with pytest.raises(ValueError, match="hard_brake_fraction must be in"):
        TrafficConfig(hard_brake_fraction=1.5)


def test_bend_speeds_keep_the_lateral_acceleration_and_brake_ahead():
    step, radius = 0.5, 20.0
    straight = np.stack([np.arange(0, 100.0, 0.25), np.zeros(400)], -1)
    angle = np.linspace(0, math.pi / 2, 400)
    arc = np.stack([100 + radius * np.sin(angle), radius * (1 - np.cos(angle))], -1)
    routes = _pack([(np.concatenate([straight, arc]), math.inf, -1)], step)
    allowed = _bend_speeds(routes, 3.0, 2.0)
    s = np.arange(len(allowed)) * step
    inside = (s > 110) & (s < 125)
    np.testing.assert_allclose(allowed[inside], math.sqrt(3.0 * radius), rtol=0.02)
    ahead = s[(s > 40) & (s < 90)]  # v^2 = a R + 2 b (s_bend - s)
    np.testing.assert_allclose(allowed[(s > 40) & (s < 90)],
                               np.sqrt(3.0 * radius + 2 * 2.0 * (100 - ahead)), rtol=0.03)


def _accelerations(scene, seeds=range(6)):
    """World-frame ``(longitudinal, lateral)`` accelerations (m/s^2) of the moving vehicles near
    the ego."""
    lon, lat = [], []
    for seed in seeds:
        world = simulate_world(np.random.default_rng(seed), scene, sensor_range=80.0)
        moving = ~world.parked
        moving[world.cav] = False
        xy, yaw = world.xy[:, moving], np.unwrap(world.yaw[:, moving], axis=0)
        ok = world.active[:, moving][2:] & world.active[:, moving][:-2]
        near = np.hypot(*(xy - world.xy[:, world.cav[0]][:, None]).transpose(2, 0, 1)) < 80
        v = np.hypot(*np.diff(xy, axis=0).transpose(2, 0, 1)) / scene.dt
        ok &= near[2:] & (v[1:] > 0.5)
        lon.append((np.diff(v, axis=0) / scene.dt)[ok])
        lat.append((v[1:] * np.diff(yaw[1:], axis=0) / scene.dt)[ok])
    return np.concatenate(lon), np.abs(np.concatenate(lat))


def test_manoeuvres_brake_hard_and_slow_for_turns():
    scene = SynthConfig.default(scenario="manoeuvres").scene
    off = dataclasses.replace(scene, traffic=dataclasses.replace(
        scene.traffic, turn_lateral_accel=0.0, hard_brake_fraction=0.0))
    lon, lat = _accelerations(scene)
    lon_off, lat_off = _accelerations(off)
    assert (lon < -3.5).mean() > 5 * max((lon_off < -3.5).mean(), 1e-4)  # hard braking
    assert np.percentile(lat, 99.9) < 4.5 < np.percentile(lat_off, 99.9)  # slower in turns


def test_manoeuvres_scenario_is_seeded():
    config = SynthConfig.default(sequences=1, frames=30, scenario="manoeuvres")
    a, b = generate(config, seed=7), generate(config, seed=7)
    np.testing.assert_array_equal(a.sequences[0].labels.box3d, b.sequences[0].labels.box3d)
    np.testing.assert_array_equal(a.sequences[0].detections[1].box3d,
                                  b.sequences[0].detections[1].box3d)
    other = generate(config, seed=8)
    assert not np.array_equal(a.sequences[0].labels.box3d[:5], other.sequences[0].labels.box3d[:5])
