"""A covariance learned over the V2V link against the constant one (issue 18; not a test).

    .venv/bin/python -m bench.link_learned --policy runs/ppo_link_synthetic/best_policy.pt

On the synthetic test seed (``--synth-seed 1000``, 4 sequences: the PG learners' test set), or
the V2V4Real ``--split`` under ``--data-root``,
CAV 1's messages reach the receiver over each ``--links`` setting ``LATENCY_MS/LOSS`` (default
200/0.3, the issue's bar, and 100/0.1, 300/0.5), drawn with each of ``--link-seeds``; the
multi-sensor KF tracks them with the constant covariance and with the learned, age-aware one
(``--policy``, trained by ``configs/ppo_link_synthetic.yaml`` on train with random delays), and
both are evaluated under both protocols (AMOTA %, mean over the link seeds, and per seed).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from trackenv.data import synthetic
from trackenv.data.v2v4real import load_label_folder
from trackenv.envs import functional as core
from trackenv.metrics import evaluate
from trackenv.policy.covariance_network import covariance_module, load_policy


def amota(data, labels, config, policy) -> tuple[float, float]:
    tables = core.rollout_tracks(data, config=config, policy=policy)
    return tuple(100 * evaluate(tables, labels, list(data.entries), protocol=p)["AMOTA"]
                 for p in ("reference", "strict"))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy", required=True)
    parser.add_argument("--data-root", default=None,
                        help="V2V4Real folder (its --split); default: the synthetic test seed")
    parser.add_argument("--split", default="test")
    parser.add_argument("--synth-seed", type=int, default=1000)
    parser.add_argument("--sequences", type=int, default=4)
    parser.add_argument("--links", nargs="+", default=["200/0.3", "100/0.1", "300/0.5"])
    parser.add_argument("--link-seeds", type=int, nargs="+", default=[0, 1, 2])
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    if args.data_root is not None:
        data = core.load_v2v4real(args.data_root, split=args.split)
        labels = load_label_folder(Path(args.data_root) / "labels" / args.split,
                                   list(data.entries))
        where = f"V2V4Real {args.split}"
    else:
        scen = synthetic.generate(synthetic.SynthConfig.default(sequences=args.sequences),
                                  seed=args.synth_seed, split="test")
        data, labels = core.from_scenario(scen), dict(scen.labels)
        where = f"synthetic test seed {args.synth_seed}, {args.sequences} sequences"
    net = load_policy(args.policy).eval()
    scale = float(torch.load(args.policy, weights_only=True).get("action_scale", 2.0))
    policy = covariance_module(net)
    print(f"{where}; policy {args.policy}")
    print("| latency ms / loss | constant ref | strict | learned ref | strict | per link seed"
          " (constant -> learned, ref / strict) |")
    print("|---|---|---|---|---|---|")
    for spec in args.links:
        latency, loss = (float(v) for v in spec.split("/"))
        rows = []
        for seed in args.link_seeds:
            config = core.EnvConfig(latency_ms=latency, packet_loss=loss, link_seed=seed,
                                    action_scale=scale)
            d = data.to(config.torch_dtype)
            rows.append(amota(d, labels, config, None) + amota(d, labels, config, policy))
        mean = np.mean(rows, 0)
        per = "; ".join(f"{r[0]:.2f} -> {r[2]:.2f} / {r[1]:.2f} -> {r[3]:.2f}" for r in rows)
        print(f"| {latency:g} / {100 * loss:g}% | {mean[0]:.2f} | {mean[1]:.2f} | {mean[2]:.2f} |"
              f" {mean[3]:.2f} | {per} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
