"""What both shells of the multi-agent sending env build first (PettingZoo,
:mod:`trackenv.envs.multiagent_pz`; TorchRL, :mod:`trackenv.envs.multiagent_torchrl`): the two
configurations from flat keyword arguments (:func:`send_configs`), the data
(:func:`load_send_data`: a synthetic scenario with any number of CAVs, or the V2V4Real files),
the agents' names and the one table of per-agent observation shapes and bounds
(:func:`agent_fields`) both shells' spaces are made from, and the episode draw."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np
import torch

from trackenv.data import synthetic
from trackenv.envs.data_sources import from_scenario, load_v2v4real
from trackenv.envs.env_config import EnvConfig
from trackenv.envs.episodes import sample_episodes
from trackenv.envs.observation import num_output_slots
from trackenv.envs.send_env import SendData, send_data
from trackenv.envs.sending import SendConfig
from trackenv.envs.track_data import TrackData

__all__ = ["send_configs", "load_send_data", "agent_names", "agent_fields", "draw_episodes"]

_ENV_FIELDS = tuple(f.name for f in dataclasses.fields(EnvConfig))
_SEND_FIELDS = tuple(f.name for f in dataclasses.fields(SendConfig))
_SEED_BOUND = 2**62


def send_configs(config: EnvConfig | None, send_config: SendConfig | None, fields: dict
                 ) -> tuple[EnvConfig, SendConfig]:
    """``(EnvConfig, SendConfig)``: ``config`` / ``send_config`` (default ones) with the flat
    keyword arguments ``fields`` replacing their fields (``window=5, byte_price=1e-3``); an
    unknown name is a TypeError listing the known ones."""
    unknown = sorted(set(fields) - set(_ENV_FIELDS) - set(_SEND_FIELDS))
    if unknown:
        raise TypeError(f"got an unexpected keyword argument {unknown[0]!r} (EnvConfig fields: "
                        f"{', '.join(_ENV_FIELDS)}; SendConfig fields: {', '.join(_SEND_FIELDS)})")
    env = dataclasses.replace(config or EnvConfig(),
                              **{k: v for k, v in fields.items() if k in _ENV_FIELDS})
    send = dataclasses.replace(send_config or SendConfig(),
                               **{k: v for k, v in fields.items() if k in _SEND_FIELDS})
    return env, send


def load_send_data(config: EnvConfig, *, data: TrackData | None = None, data_root=None,
                   split: str | None = None, cavs: Sequence[str] = ("ego", "1"),
                   detector: str = "pointpillars", data_seed: int = 0,
                   num_cavs: int | None = None) -> SendData:
    """The env's :class:`~trackenv.envs.send_env.SendData`: ``data`` if given, else the
    V2V4Real files under ``data_root`` (``cavs``, ``detector``), else the synthetic scenario of
    ``data_seed`` with ``num_cavs`` CAVs (default the scenario's 2;
    :meth:`trackenv.data.synthetic.SynthConfig.default`); split ``train`` by default."""
    if data is None and data_root is not None:
        if num_cavs is not None and num_cavs != len(cavs):
            raise ValueError(f"num_cavs = {num_cavs} but {len(cavs)} V2V4Real cavs {list(cavs)}")
        data = load_v2v4real(data_root, split=split or "train", cavs=tuple(cavs),
                             detector=detector)
    elif data is None:
        scenario = synthetic.generate(synthetic.SynthConfig.default(cavs=num_cavs),
                                      seed=data_seed, split=split or "train")
        data = from_scenario(scenario)
    return send_data(data, config)


def agent_names(sd: SendData) -> tuple[str, ...]:
    """``cav_<name>`` of every CAV after the receiver (``cav_1``, ``cav_2``, ...)."""
    return tuple(f"cav_{name}" for name in sd.captured.cav_names[1:])


def agent_fields(sd: SendData, config: EnvConfig, send_config: SendConfig) -> dict:
    """``{key: (shape, dtype, low, high)}`` of one agent's observation
    (:data:`trackenv.envs.send_env.AGENT_KEYS`; floats float32 as the shells give them, low /
    high None where unbounded)."""
    d, m = sd.captured.max_detections, num_output_slots(sd.delivered, config)
    f32, cap = np.float32, send_config.gap_cap
    return {"boxes": ((d, 7), f32, None, None), "score": ((d,), f32, 0.0, 1.0),
            "det_mask": ((d,), np.bool_, 0, 1), "receiver_gap": ((d,), f32, 0.0, cap),
            "track_gap": ((d,), f32, 0.0, cap), "tracks_box": ((m, 7), f32, None, None),
            "tracks_valid": ((m,), np.bool_, 0, 1),
            "t": ((), np.int64, 0, int(sd.captured.length.max()))}


def draw_episodes(sd: SendData, config: EnvConfig, batch: int, rng: np.random.Generator
                  ) -> dict[str, np.ndarray]:
    """``batch`` episodes (``seq``, ``start``, ``length`` numpy) drawn from ``rng``
    (:func:`trackenv.envs.episodes.sample_episodes` with a generator seeded from it)."""
    generator = torch.Generator().manual_seed(int(rng.integers(_SEED_BOUND)))
    drawn = sample_episodes(sd.captured, batch, window=config.window, generator=generator)
    return {k: drawn[k].numpy() for k in ("seq", "start", "length")}
