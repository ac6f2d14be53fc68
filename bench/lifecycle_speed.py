"""The cost of the life-cycle actions (``EnvConfig(track_actions=True)``): gymnasium env steps/s
with and without them, on the same data and random actions (drawn beforehand), interleaved,
best of ``--repeats``; and ``core.rollout_tracks`` of a pass-through policy against the plain
runner (frames/s).

    OMP_NUM_THREADS=1 .venv/bin/python -m bench.lifecycle_speed \\
        --data-root ../shared/data/v2v4real --split train
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import torch
from tensordict import TensorDict

import trackenv.envs  # noqa: F401  (registers the ids)
from bench.env_speed import gym_rate
from trackenv.envs import functional as core


def _gym_rate(data: core.TrackData, track_actions: bool, steps: int) -> float:
    return gym_rate(gym.make("trackenv/CoopTrack-v0", data=data, track_actions=track_actions),
                    steps)


def _pass_through(obs: TensorDict) -> TensorDict:
    action = TensorDict(residuals=torch.zeros(obs["boxes"].shape[:-1] + (core.ACTION_DIM,)),
                        track=torch.zeros(obs["track_mask"].shape + (3,)),
                        batch_size=obs.batch_size)
    return TensorDict(action=action, batch_size=obs.batch_size)


def _rollout_rate(data: core.TrackData, track_actions: bool) -> float:
    config = core.EnvConfig(track_actions=track_actions, window=None)
    start = time.perf_counter()
    core.rollout_tracks(data, config=config, policy=_pass_through if track_actions else None)
    return int(data.length.sum()) / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data-root", default=None, help="V2V4Real folder (default synthetic)")
    parser.add_argument("--split", default="train")
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    data = core.load_data(data_root=args.data_root, split=args.split)
    rates: dict[str, list[float]] = {}
    for _ in range(args.repeats):
        for flag in (False, True):
            rates.setdefault(f"gym track_actions={flag} (steps/s)", []).append(
                _gym_rate(data, flag, args.steps))
            rates.setdefault(f"rollout track_actions={flag} (frames/s)", []).append(
                _rollout_rate(core.env_data(data, core.EnvConfig()), flag))
    for name, values in rates.items():
        print(f"{name}: {max(values):.1f}")


if __name__ == "__main__":
    main()
