"""Time one supervised epoch over the whole V2V4Real train split (7105 frames, 32 sequences).

    .venv/bin/python bench/supervised_epoch_time.py [--config configs/supervised_v2v4real.yaml]
        [--repeats 2]

Prints the seconds per epoch (data loading excluded), the number of optimiser steps and the
load average: the CPU is shared with other processes, so repeat and report the spread.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time

import torch

from learners.supervised import SupervisedConfig, load_v2v4real, train_epoch
from trackenv.config import load_config
from trackenv.policy import CovarianceNet


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default="configs/supervised_v2v4real.yaml")
    parser.add_argument("--repeats", type=int, default=2)
    args = parser.parse_args()
    config = dataclasses.replace(load_config(args.config, SupervisedConfig), progress=False)
    torch.set_num_threads(config.threads)
    seqs = load_v2v4real(config.data.detections, config.data.labels)  # all 32 train sequences
    frames = sum(s.num_frames for s in seqs)
    torch.manual_seed(config.seed)
    net = CovarianceNet(config.net)
    opt = torch.optim.Adam(net.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    for r in range(1, args.repeats + 1):
        load_before = os.getloadavg()[0]
        t0 = time.perf_counter()
        stats = train_epoch(net, opt, seqs, config, epoch=r)
        dt = time.perf_counter() - t0
        print(f"epoch {r}: {dt:.1f} s for {frames} frames ({frames / dt:.0f} frames/s), "
              f"{stats['steps']} steps, loss {stats['train_loss']:.4f}; load average "
              f"{load_before:.2f} -> {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs, "
              f"torch threads {torch.get_num_threads()}")


if __name__ == "__main__":
    main()
