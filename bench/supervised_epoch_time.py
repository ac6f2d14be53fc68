"""Time one supervised epoch over the whole V2V4Real train split (7105 frames, 32 sequences).

    OMP_NUM_THREADS=1 .venv/bin/python -m bench.supervised_epoch_time \\
        [--config configs/supervised_v2v4real.yaml] [--repeats 2]

The epoch steps the env (:func:`trackenv.envs.functional.step`) with gradients through every window,
as ``learners/supervised.py`` trains. Prints the seconds per epoch (data loading excluded), the
optimiser steps, the env steps and the load average: the CPU is shared with other processes, so
repeat, compare against the code before a change in the same sitting, and report the spread.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time

import torch

from learners.sets import load_eval_sets
from learners.supervised import SupervisedConfig, train_epoch
from trackenv.config_io import load_config
from trackenv.policy.covariance_network import CovarianceNet


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default="configs/supervised_v2v4real.yaml")
    parser.add_argument("--repeats", type=int, default=2)
    args = parser.parse_args()
    config = dataclasses.replace(load_config(args.config, SupervisedConfig), progress=False)
    # all 32 train sequences (none held out)
    config = dataclasses.replace(config, data=dataclasses.replace(config.data, val_sequences=()))
    torch.set_num_threads(config.threads)
    train, _, _ = load_eval_sets(config.data)
    env = config.env_config()
    data = train.data.to(env.torch_dtype)
    frames = int(data.length.sum())
    torch.manual_seed(config.seed)
    net = CovarianceNet(config.net)
    opt = torch.optim.Adam(net.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    for r in range(1, args.repeats + 1):
        load_before = os.getloadavg()[0]
        t0 = time.perf_counter()
        stats = train_epoch(net, opt, data, config, epoch=r, env=env)
        dt = time.perf_counter() - t0
        print(f"epoch {r}: {dt:.1f} s for {frames} frames ({frames / dt:.0f} frames/s), "
              f"{stats['updates']} steps, {stats['env_steps']} env steps, loss "
              f"{stats['train_loss']:.4f}; load average {load_before:.2f} -> "
              f"{os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs, torch threads "
              f"{torch.get_num_threads()}")


if __name__ == "__main__":
    main()
