"""Environment steps per second (one step = one env-frame; a call with ``B`` envs counts ``B``).

Zero actions, no gradients, on the embedded synthetic scenario (windows of 10 frames, autoreset)
or the V2V4Real files (``--data-root``). Three entry points: the functional core
(``trackenv.core.step``), the TorchRL ``TrackEnv`` and the gymnasium vector env.

    .venv/bin/python bench/env_speed.py --batch 1 64 --steps 30 --repeats 3

Prints one line per (interface, B): median steps/s over the repeats, and the range.
``--profile`` then profiles the core at the largest ``B`` and prints where the time goes (the
exact GIoU loop, ``geometry.kernels._overlap_kernel``, bounds what the rest can gain).
``--detection-reward error|iou`` adds the per-detection rewards (what ``credit: detection``
learners use) to every step.
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import statistics
import time
from pathlib import Path

import numpy as np
import torch

from trackenv import core
from trackenv.envs.gym_env import CoopTrackVectorEnv
from trackenv.envs.torchrl_env import TrackEnv


def _core_rate(data, config, batch: int, steps: int) -> float:
    gen = torch.Generator().manual_seed(0)
    state, obs = core.reset(data, core.sample_episodes(data, batch, window=config.window,
                                                       generator=gen), config=config)
    action = torch.zeros(obs["boxes"].shape[:-1] + (core.ACTION_DIM,), dtype=obs["boxes"].dtype)
    start = time.perf_counter()
    with torch.no_grad():
        for _ in range(steps):
            state, obs, _, done = core.step(data, state, action, config=config)
            if bool(done.any()):
                fresh, _ = core.reset(data, core.sample_episodes(
                    data, batch, window=config.window, generator=gen), config=config)
                state = core.where_reset(done[:, 0], fresh, state)
    return batch * steps / (time.perf_counter() - start)


def _torchrl_rate(data, config, batch: int, steps: int) -> float:
    env = TrackEnv(batch_size=[batch], data=data, config=config)
    td = env.reset()
    action = torch.zeros(env.action_spec.shape, dtype=env.action_spec.dtype)
    start = time.perf_counter()
    with torch.no_grad():
        for _ in range(steps):
            td["action"] = action
            _, td = env.step_and_maybe_reset(td)
    return batch * steps / (time.perf_counter() - start)


def _gym_rate(data, config, batch: int, steps: int) -> float:
    env = CoopTrackVectorEnv(batch, data=data, config=config)
    env.reset(seed=0)
    action = np.zeros(env.action_space.shape, dtype=np.float32)
    start = time.perf_counter()
    for _ in range(steps):
        env.step(action)
    return batch * steps / (time.perf_counter() - start)


RATES = {"core": _core_rate, "torchrl": _torchrl_rate, "gym-vector": _gym_rate}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, nargs="+", default=[1, 64])
    parser.add_argument("--steps", type=int, default=30, help="calls per measurement")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--interfaces", nargs="+", default=list(RATES), choices=list(RATES))
    parser.add_argument("--threads", type=int, default=None, help="torch.set_num_threads")
    parser.add_argument("--data-root", default=None, help="V2V4Real folder (default: synthetic)")
    parser.add_argument("--detection-reward", default=None, choices=["error", "iou"],
                        help="also compute the per-detection rewards each step")
    parser.add_argument("--profile", action="store_true",
                        help="profile the core at the largest B (time per env step by function)")
    args = parser.parse_args(argv)
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    config = core.EnvConfig(detection_reward=args.detection_reward)
    data = core.load_data(data_root=args.data_root).to(config.torch_dtype)
    print(f"data: {data.num_sequences} sequences, C={data.num_cavs}, D={data.max_detections}; "
          f"torch threads {torch.get_num_threads()}")
    for name in args.interfaces:
        for batch in args.batch:
            RATES[name](data, config, batch, 2)  # warm-up
            rates = [RATES[name](data, config, batch, args.steps) for _ in range(args.repeats)]
            print(f"{name:10s} B={batch:3d}: {statistics.median(rates):9.1f} steps/s "
                  f"(range {min(rates):.1f}..{max(rates):.1f}, {args.repeats} x {args.steps} "
                  f"calls)", flush=True)
    if args.profile:
        _profile(data, config, max(args.batch), args.steps)
    return 0


def _profile(data, config, batch: int, steps: int, top: int = 8) -> None:
    profiler = cProfile.Profile()
    profiler.runcall(_core_rate, data, config, batch, steps)
    stats = pstats.Stats(profiler)
    total = stats.total_tt
    print(f"profile, core B={batch}: {1e6 * total / (batch * steps):.0f} us per env step"
          " (profiled); by own time:")
    rows = sorted(stats.stats.items(), key=lambda kv: -kv[1][2])[:top]
    for (path, line, name), (_, _, own, _, _) in rows:
        print(f"  {1e6 * own / (batch * steps):7.1f} us/step {100 * own / total:5.1f}%  "
              f"{Path(path).name}:{line}({name})")


if __name__ == "__main__":
    raise SystemExit(main())
